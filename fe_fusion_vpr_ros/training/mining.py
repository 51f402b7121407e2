"""Weak supervision from positions: potential positives, the best positive, hard negatives.

The scheme of NetVLAD (Arandjelovic et al., CVPR 2016), which Event-VPR and FE-Fusion-VPR
train with. Only positions are known, not which database image shows the query's place, so:

* the *potential positives* of a query are the database samples within ``positive_radius``
  (lambda = 25 m); the one used is the potential positive nearest to the query in
  descriptor space (the best match under the current network). A query with none (a GPS
  offset, a detour off the database route) cannot be trained on: it is skipped and
  counted (:attr:`TripletMiner.without_positive`), and only a set where no query has one
  is refused;
* *negatives* are database samples farther than ``negative_radius`` (delta = 75 m); samples
  between the radii are neither (they may or may not show the place);
* *hard negatives*: from a random sample of ``candidates`` (1000) negatives per query, the
  ``negatives`` (10) nearest to the query in descriptor space among those that still
  violate the margin (``d(q, n)^2 < d(q, p)^2 + margin``); a query with none is skipped,
  its loss would be zero.

Descriptor distances come from a cache of database and query descriptors that the trainer
recomputes every ``cache_refresh_queries`` queries, as NetVLAD's reference code does.
Positive and negative sets are found once, by FAISS range search over positions
(:func:`fe_fusion_vpr_ros.evaluation.positives_within`). Mining draws from a caller's
``numpy.random.Generator`` only, in query order, and the number of draws does not depend on
the descriptors, so a seed fixes every triplet.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fe_fusion_vpr_ros.evaluation.metrics import positives_within
from fe_fusion_vpr_ros.training.errors import TrainingError

__all__ = ['MinedTriplets', 'Triplet', 'TripletMiner', 'require_positions']


@dataclass(frozen=True)
class Triplet:
    """One training tuple: a query, its best potential positive and its hard negatives."""

    query: int  # row on the query side
    positive: int  # row on the database side
    negatives: tuple[int, ...]  # rows on the database side, hardest first


@dataclass(frozen=True)
class MinedTriplets:
    """The tuples mined for a block of queries, and how many queries gave none, and why."""

    triplets: tuple[Triplet, ...]
    skipped: int  # no hard negative violated the margin
    without_positive: int = 0  # no database sample within the positive radius


class TripletMiner:
    """Potential positives and negatives of every query, and hard-negative mining over them."""

    def __init__(self, database_positions: np.ndarray, query_positions: np.ndarray, *,
                 positive_radius: float = 25.0, negative_radius: float = 75.0, candidates: int = 1000,
                 negatives: int = 10, margin: float = 0.1) -> None:
        database = require_positions(database_positions, 'database')
        queries = require_positions(query_positions, 'query')
        if not 0 < positive_radius <= negative_radius:
            msg = (f'mining: need 0 < positive radius <= negative radius, got {positive_radius} m and '
                   f'{negative_radius} m')
            raise TrainingError(msg)
        if candidates < 1 or negatives < 1 or margin <= 0:
            msg = (f'mining: candidates and negatives must be >= 1 and the margin > 0, got {candidates}, '
                   f'{negatives} and {margin}')
            raise TrainingError(msg)
        self.database_size = len(database)
        self.query_size = len(queries)
        self.candidates = candidates
        self.negatives = negatives
        self.margin = margin
        self.potential_positives = positives_within(database, queries, positive_radius)
        self.non_negatives = positives_within(database, queries, negative_radius)
        #: Query rows without a database sample within ``positive_radius``: never mined, counted.
        self.without_positive = np.array([i for i, positives in enumerate(self.potential_positives)
                                          if positives.size == 0], dtype=np.int64)
        #: Query rows that can be trained on, in order (what an epoch permutes).
        self.trainable_queries = np.setdiff1d(np.arange(len(queries)), self.without_positive)
        if not self.trainable_queries.size:
            msg = (f'mining: none of the {len(queries)} queries has a database sample within {positive_radius} m '
                   f'(first: query 0 at {queries[0].tolist()}); the query traverse must revisit the database '
                   'traverse (check the GPS offset and that both drive the same route)')
            raise TrainingError(msg)
        crowded = [i for i, near in enumerate(self.non_negatives) if near.size == len(database)]
        if crowded:
            extent = float(np.linalg.norm(database.max(axis=0) - database.min(axis=0)))
            msg = (f'mining: for {len(crowded)} of {len(queries)} queries (first: query {crowded[0]}) no '
                   f'database sample lies beyond the negative distance {negative_radius} m: the database '
                   f'traverse spans only {extent:.1f} m; use a longer traverse or a smaller negative radius')
            raise TrainingError(msg)
        self._database = database

    def mine(self, query_ids: np.ndarray, query_descriptors: np.ndarray, database_descriptors: np.ndarray,
             rng: np.random.Generator) -> MinedTriplets:
        """Triplets for ``query_ids`` (query-side rows) from cached descriptors, in that order.

        ``query_descriptors`` holds one row per id in ``query_ids``; ``database_descriptors``
        one row per database sample.
        """
        query_ids = np.asarray(query_ids, dtype=np.int64)
        queries = np.asarray(query_descriptors, dtype=np.float32)
        database = np.asarray(database_descriptors, dtype=np.float32)
        if (queries.ndim != 2 or queries.shape[0] != len(query_ids) or database.ndim != 2
                or database.shape != (self.database_size, queries.shape[1])):
            msg = (f'mining: expected {len(query_ids)} query descriptors and {self.database_size} database '
                   f'descriptors of one dimension, got {queries.shape} and {database.shape}')
            raise TrainingError(msg)
        if query_ids.size and (query_ids.min() < 0 or query_ids.max() >= self.query_size):
            msg = f'mining: query ids must lie in [0, {self.query_size}), got {query_ids.min()}..{query_ids.max()}'
            raise TrainingError(msg)
        database_norms = np.einsum('ij,ij->i', database, database)
        triplets: list[Triplet] = []
        skipped = without_positive = 0
        for query_id, descriptor in zip(query_ids.tolist(), queries, strict=True):
            candidates = self._negative_candidates(query_id, rng)  # drawn first: draws stay one per query
            positives = self.potential_positives[query_id]
            if positives.size == 0:
                without_positive += 1
                continue
            own_norm = float(descriptor @ descriptor)
            positive_distances = own_norm + database_norms[positives] - 2 * (database[positives] @ descriptor)
            best = int(np.argmin(positive_distances))
            negative_distances = own_norm + database_norms[candidates] - 2 * (database[candidates] @ descriptor)
            violating = np.flatnonzero(negative_distances < positive_distances[best] + self.margin)
            if violating.size == 0:
                skipped += 1
                continue
            hardest = violating[np.argsort(negative_distances[violating], kind='stable')[:self.negatives]]
            triplets.append(Triplet(query_id, int(positives[best]), tuple(int(i) for i in candidates[hardest])))
        return MinedTriplets(tuple(triplets), skipped, without_positive)

    def _negative_candidates(self, query_id: int, rng: np.random.Generator) -> np.ndarray:
        """Up to ``candidates`` distinct database rows beyond the negative radius, drawn uniformly."""
        excluded = self.non_negatives[query_id]  # sorted
        allowed = self.database_size - excluded.size
        ranks = np.sort(rng.choice(allowed, size=min(self.candidates, allowed), replace=False))
        # The r-th allowed row is r plus the number of excluded rows at or below it.
        shifted = excluded - np.arange(excluded.size)
        return ranks + np.searchsorted(shifted, ranks, side='right')


def require_positions(positions: np.ndarray, side: str) -> np.ndarray:
    """``positions`` as float64 (n, 2|3); :class:`TrainingError` when empty or any is missing (NaN)."""
    array = np.asarray(positions, dtype=np.float64)
    if array.ndim != 2 or array.shape[0] == 0 or array.shape[1] not in (2, 3):
        msg = f'no {side} positions (expected an (n, 2) or (n, 3) array, got shape {array.shape})'
        raise TrainingError(msg)
    missing = ~np.isfinite(array).all(axis=1)
    if missing.any():
        msg = (f'{int(missing.sum())} of {len(array)} {side} samples have no position (first: '
               f'sample {int(np.flatnonzero(missing)[0])}); training needs a ground-truth position for '
               'every sample')
        raise TrainingError(msg)
    return array
