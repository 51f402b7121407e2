"""A map queried with a traverse, scored as the paper does: Recall@N, PR curve, F1-max.

A retrieval is correct when the retrieved place lies within ``radius_m`` of the query's
true position (the paper's phi = 75 m). Queries without a position cannot be judged and are
left out. Queries whose ball holds no map place are out of the headline Recall@N and the PR
curve's denominator (:func:`precision_recall`), and counted against ``recall_all_queries``
(every judged query, as VPR-methods-evaluation counts); both are reported with the count.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fe_fusion_vpr_ros.database import PlaceDatabase
from fe_fusion_vpr_ros.errors import FeFusionVprError
from fe_fusion_vpr_ros.evaluation.metrics import PrecisionRecall, positives_within, precision_recall, recall_at_n

__all__ = ['RetrievalEvaluation', 'evaluate_retrieval', 'map_positions', 'rank_database', 'score_rankings']


@dataclass(frozen=True)
class RetrievalEvaluation:
    """Scores of one query traverse against one map, at one radius."""

    recall: dict[int, float]  # over the queries with a positive
    curve: PrecisionRecall
    queries: int  # with a position
    queries_without_position: int
    top1_correct: np.ndarray  # (queries,) bool, for the queries with a position
    query_positions: np.ndarray  # (queries, 3)
    recall_all_queries: dict[int, float] = field(default_factory=dict)  # over every query with a position
    radius_m: float = 75.0

    def summary(self) -> dict[str, float | int]:
        """The figures of ``results.json``: both Recall@N denominators, F1-max, recall at 100%/99% precision."""
        return {'radius_m': self.radius_m, **{f'recall@{n}': value for n, value in self.recall.items()},
                **{f'recall@{n}_all_queries': value for n, value in self.recall_all_queries.items()},
                'f1_max': self.curve.f1_max, 'recall@100%precision': self.curve.recall_at_full_precision,
                'recall@99%precision': self.curve.recall_at_99_precision,
                'queries': self.queries, 'queries_without_position': self.queries_without_position,
                'queries_without_positive': self.curve.queries_without_positive}


def map_positions(database: PlaceDatabase) -> np.ndarray:
    """(N, 3) place positions of ``database`` in id order; NaN rows for places without one."""
    return np.array([p.position if p.position is not None else (np.nan,) * 3
                     for p in database.places(np.arange(len(database)))], dtype=np.float64).reshape(-1, 3)


def score_rankings(predictions: np.ndarray, top1_scores: np.ndarray, places_at: np.ndarray,
                   query_positions: np.ndarray, *, radius_m: float = 75.0,
                   ns: tuple[int, ...] = (1, 5, 10, 20)) -> RetrievalEvaluation:
    """Score ranked place ids (queries, k), best first (-1 = none), and each query's top-1 score.

    Any matcher's ranking is scored the same way: the network's search, the SAD baseline,
    sequence matching. ``places_at`` holds the map's positions (NaN = unknown), row per id;
    queries without a position are left out.
    """
    places_at = np.asarray(places_at, dtype=np.float64).reshape(-1, 3)
    query_positions = np.asarray(query_positions, dtype=np.float64).reshape(-1, 3)
    known_map = np.isfinite(places_at).all(axis=1)
    if not known_map.any():
        raise FeFusionVprError('the map has no place positions: evaluation needs positions (build it with --gps '
                               'or a position topic)')
    known = np.isfinite(query_positions).all(axis=1)
    if not known.any():
        raise FeFusionVprError('no query keyframe has a position: evaluation needs positions (--gps or a position '
                               'topic)')
    predictions = np.asarray(predictions, dtype=np.int64)[known]
    scores = np.asarray(top1_scores, dtype=np.float64)[known]
    # Places without a position are never positives: search only the known ones, then map
    # their row numbers back to place ids.
    ids = np.flatnonzero(known_map)
    positives = [ids[found] for found in positives_within(places_at[known_map], query_positions[known], radius_m)]
    recall = recall_at_n(predictions, positives, ns=ns)
    everyone = recall_at_n(predictions, positives, ns=ns, denominator='all')
    curve = precision_recall(predictions[:, 0], scores, positives)
    correct = np.array([row[0] in truth for row, truth in zip(predictions, positives, strict=True)], dtype=bool)
    return RetrievalEvaluation(recall, curve, int(known.sum()), int((~known).sum()), correct, query_positions[known],
                               everyone, float(radius_m))


def rank_database(database: PlaceDatabase, query_descriptors: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Each query's ``k`` best place ids (queries, k; -1 = none) and top-1 similarity, searched once.

    Kept apart from the scoring so one search serves every radius of an evaluation.
    """
    results = database.search(query_descriptors, k=k) if len(query_descriptors) else []
    predictions = np.full((len(results), k), -1, dtype=np.int64)
    for row, result in zip(predictions, results, strict=True):
        row[:len(result.ids)] = result.ids
    similarities = np.array([r.similarities[0] if len(r.ids) else -1.0 for r in results])
    return predictions, similarities


def evaluate_retrieval(database: PlaceDatabase, query_descriptors: np.ndarray, query_positions: np.ndarray, *,
                       radius_m: float = 75.0, ns: tuple[int, ...] = (1, 5, 10, 20)) -> RetrievalEvaluation:
    """Search ``database`` with every query and score the ranked results (:func:`score_rankings`)."""
    predictions, similarities = rank_database(database, query_descriptors, max(ns))
    return score_rankings(predictions, similarities, map_positions(database), query_positions,
                          radius_m=radius_m, ns=ns)
