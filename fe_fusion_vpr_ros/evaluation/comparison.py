"""Several matchers scored on the very same keyframes: the network, the SAD baseline, and sequences of each.

A figure for the network means little without its yardstick beside it. Each matcher here
is a (queries, places) single-frame difference matrix (lower = more alike): the network's
is one minus the cosine similarity of its descriptors, the SAD baseline's the mean absolute
difference of patch-normalised thumbnails (:mod:`fe_fusion_vpr_ros.matching.sad`). Each is
scored alone and, for every sequence length asked for, through sequence matching
(:mod:`fe_fusion_vpr_ros.matching.sequence`), with the same positions, radius and metrics
(:func:`~fe_fusion_vpr_ros.evaluation.retrieval.score_rankings`); a row's top-1 score for the
PR curve is its negated (sequence) difference.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from fe_fusion_vpr_ros.errors import FeFusionVprError
from fe_fusion_vpr_ros.evaluation.retrieval import RetrievalEvaluation, score_rankings
from fe_fusion_vpr_ros.matching import SequenceSettings, match_sequences, rank_places

__all__ = ['MatcherScores', 'compare_matchers', 'descriptor_differences']


@dataclass(frozen=True)
class MatcherScores:
    """One row of a comparison: a matcher, its sequence length, and its scores."""

    matcher: str
    sequence_length: int
    evaluation: RetrievalEvaluation
    #: Queries scored with a shorter line than asked for (the first of each query traverse).
    shorter_sequences: int = 0

    @property
    def label(self) -> str:
        return self.matcher if self.sequence_length == 1 else f'{self.matcher} + sequence {self.sequence_length}'

    def summary(self) -> dict[str, float | int | str]:
        return {'matcher': self.matcher, 'sequence_length': self.sequence_length,
                'shorter_sequences': self.shorter_sequences, **self.evaluation.summary()}


def descriptor_differences(query_descriptors: np.ndarray, map_descriptors: np.ndarray) -> np.ndarray:
    """(Q, N) float32 ``1 - cosine`` of L2-normalised descriptors (the network's single-frame differences)."""
    queries = np.asarray(query_descriptors, dtype=np.float32)
    places = np.asarray(map_descriptors, dtype=np.float32)
    if queries.ndim != 2 or places.ndim != 2 or queries.shape[1] != places.shape[1]:
        msg = f'descriptors must be (Q, D) and (N, D) with one D, got {queries.shape} and {places.shape}'
        raise FeFusionVprError(msg)
    return (1.0 - queries @ places.T).astype(np.float32)


def compare_matchers(differences: Mapping[str, np.ndarray], map_positions: np.ndarray, query_positions: np.ndarray,
                     *, sequence_lengths: Sequence[int] = (1,), map_traverses: np.ndarray | None = None,
                     query_traverses: np.ndarray | None = None, radius_m: float | Sequence[float] = 75.0,
                     ns: tuple[int, ...] = (1, 5, 10, 20),
                     sequence: SequenceSettings | None = None) -> list[MatcherScores]:
    """Score each matcher's difference matrix alone and as sequences of each length, row by row.

    Several radii give one row per radius for each ranking, which is computed once.
    ``map_traverses`` and ``query_traverses`` label the places' and the queries'
    traverses (sequences never cross them; by default each side is one traverse); the
    queries are in travel order. ``sequence`` gives the slopes (its length is
    replaced by each of ``sequence_lengths``).
    """
    settings = sequence or SequenceSettings()
    radii = (radius_m,) if isinstance(radius_m, int | float) else tuple(radius_m)
    k = max(ns)
    rows = []
    for matcher, matrix in differences.items():
        matrix = np.asarray(matrix, dtype=np.float32)
        if matrix.shape != (len(query_positions), len(map_positions)):
            msg = (f'{matcher}: the difference matrix is {matrix.shape}, but there are {len(query_positions)} '
                   f'queries and {len(map_positions)} places')
            raise FeFusionVprError(msg)
        for length in sequence_lengths:
            shorter = 0
            if length == 1:
                ids, best = rank_places(matrix, k)
            else:
                matches = match_sequences(matrix, replace(settings, length=length),
                                          map_traverses=map_traverses, query_traverses=query_traverses)
                ids, best = matches.ranked(k)
                shorter = int((matches.lengths < length).sum())
            for radius in radii:
                evaluation = score_rankings(ids, -best[:, 0], map_positions, query_positions, radius_m=radius, ns=ns)
                rows.append(MatcherScores(matcher, length, evaluation, shorter))
    return rows
