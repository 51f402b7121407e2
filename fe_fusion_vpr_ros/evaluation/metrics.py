"""Retrieval metrics, written once and checked against brute force in the tests.

Conventions (as in the FE-Fusion-VPR paper and the VPR benchmarks it follows):

* A retrieval is correct when the retrieved place lies within ``radius`` metres (75 m in
  the paper) of the query's ground-truth position. Positives are found with a FAISS range
  search over positions, so city-scale maps cost no dense distance matrix.
* Recall@N is the fraction of queries *that have at least one positive* whose top-N
  contains a positive. Queries with no positive in the map cannot be recalled and are left
  out of that denominator (their count is reported). ``denominator='all'`` counts every
  query instead, as the common benchmark code (VPR-methods-evaluation) does: a query with
  no positive is then a miss. Both are reported, since they differ exactly when the query
  traverse leaves the map's coverage.
* The precision-recall curve sweeps a threshold over the top-1 similarity: a query is
  accepted when its best similarity is at least the threshold; an accepted query is a true
  positive when its top-1 is correct. Precision = TP / accepted, recall = TP / queries with
  a positive. F1-max is the best harmonic mean over the sweep. Recall at 100% precision is
  the largest recall of a threshold that accepts no wrong match (0 when the best-scored
  query is already wrong): what a loop-closure back end that trusts every accepted match gets.
  Recall at 99% precision is the same at a threshold allowing one wrong match in a hundred.
* Positions stay float64 end to end: float32 keeps only about 0.5 m at a UTM northing of
  5,000 km, and FAISS's float32 squared distances lose far more, so FAISS only pre-selects
  candidates around a common origin and the exact float64 distance decides.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import faiss
import numpy as np

from fe_fusion_vpr_ros.errors import FeFusionVprError

__all__ = ['PrecisionRecall', 'positives_within', 'precision_recall', 'recall_at_n']

_DENOMINATORS = ('with_positive', 'all')


def _positions(array: np.ndarray, name: str) -> np.ndarray:
    positions = np.ascontiguousarray(array, dtype=np.float64)
    if positions.ndim != 2 or positions.shape[1] not in (2, 3) or not np.isfinite(positions).all():
        msg = f'{name} must be a finite (n, 2) or (n, 3) array of metric positions, got shape {positions.shape}'
        raise FeFusionVprError(msg)
    return positions


def positives_within(map_positions: np.ndarray, query_positions: np.ndarray,
                     radius: float) -> list[np.ndarray]:
    """For each query, the sorted ids of map places within ``radius`` metres."""
    database = _positions(map_positions, 'map_positions')
    queries = _positions(query_positions, 'query_positions')
    if database.shape[1] != queries.shape[1]:
        msg = f'map positions are {database.shape[1]}-D but query positions are {queries.shape[1]}-D'
        raise FeFusionVprError(msg)
    if radius <= 0:
        msg = f'radius must be positive, got {radius}'
        raise FeFusionVprError(msg)
    # FAISS works in float32 and ranks by |x|^2 + |y|^2 - 2xy, which rounds in proportion to
    # the squared magnitudes: centre both sets on a common float64 origin first, widen the
    # ball by that rounding bound, then keep exact float64 distances <= radius.
    origin = database.mean(axis=0) if len(database) else np.zeros(database.shape[1])
    centred_map, centred_queries = database - origin, queries - origin
    extent = max(float(np.abs(centred_map).max(initial=0.0)), float(np.abs(centred_queries).max(initial=0.0)))
    slack = radius * 1e-3 + 1e-3
    rounding = 16 * float(np.finfo(np.float32).eps) * database.shape[1] * extent ** 2
    index = faiss.IndexFlatL2(database.shape[1])
    index.add(np.ascontiguousarray(centred_map, dtype=np.float32))
    limits, _, labels = index.range_search(np.ascontiguousarray(centred_queries, dtype=np.float32),
                                           float((radius + slack) ** 2 + rounding))
    positives = []
    for i, query in enumerate(queries):
        candidates = labels[limits[i]:limits[i + 1]]
        distances = np.linalg.norm(database[candidates] - query, axis=1)
        positives.append(np.sort(candidates[distances <= radius]).astype(np.int64))
    return positives


def _correct_matrix(predictions: np.ndarray, positives: list[np.ndarray]) -> np.ndarray:
    predictions = np.asarray(predictions)
    if predictions.ndim != 2 or predictions.shape[0] != len(positives):
        msg = (f'predictions must have one row per query ({len(positives)}), '
               f'got shape {predictions.shape}')
        raise FeFusionVprError(msg)
    if not positives:
        return np.zeros((0, predictions.shape[1]), dtype=bool)
    return np.stack([np.isin(row, truth) for row, truth in zip(predictions, positives, strict=True)])


def recall_at_n(predictions: np.ndarray, positives: list[np.ndarray],
                ns: tuple[int, ...] = (1, 5, 10), *, denominator: str = 'with_positive') -> dict[int, float]:
    """Recall@N for each N in ``ns``; ``predictions`` (queries, k) holds ids best first.

    ``denominator`` is ``'with_positive'`` (queries with a positive, this package's headline)
    or ``'all'`` (every query, as VPR-methods-evaluation counts). Missing results (fewer
    than k matches) are marked with -1 and never count as correct.
    """
    if denominator not in _DENOMINATORS:
        msg = f'denominator must be one of {", ".join(_DENOMINATORS)}, got {denominator!r}'
        raise FeFusionVprError(msg)
    correct = _correct_matrix(predictions, positives)
    has_positive = np.array([truth.size > 0 for truth in positives], dtype=bool)
    if not has_positive.any():
        msg = 'no query has a positive within the radius: recall is undefined'
        raise FeFusionVprError(msg)
    hits = np.logical_or.accumulate(correct, axis=1) if correct.size else correct
    counted = has_positive if denominator == 'with_positive' else np.ones_like(has_positive)
    return {n: float(hits[counted, min(n, correct.shape[1]) - 1].mean()) for n in ns}


@dataclass(frozen=True)
class PrecisionRecall:
    """A precision-recall curve over top-1 similarity thresholds, and its F1-max."""

    thresholds: np.ndarray
    precision: np.ndarray
    recall: np.ndarray
    f1_max: float
    f1_max_threshold: float
    queries_without_positive: int
    recall_at_full_precision: float = 0.0
    recall_at_99_precision: float = 0.0

    def recall_at_precision(self, minimum: float) -> float:
        """The largest recall of a threshold whose precision is at least ``minimum`` (0 if none)."""
        enough = self.precision >= minimum
        return float(self.recall[enough].max()) if enough.any() else 0.0


def precision_recall(top1_ids: np.ndarray, top1_similarities: np.ndarray,
                     positives: list[np.ndarray]) -> PrecisionRecall:
    """PR curve and F1-max from each query's best match and its similarity."""
    ids = np.asarray(top1_ids).reshape(-1)
    scores = np.asarray(top1_similarities, dtype=np.float64).reshape(-1)
    if ids.size != len(positives) or scores.size != len(positives):
        msg = (f'need one top-1 id and similarity per query ({len(positives)}), '
               f'got {ids.size} ids and {scores.size} similarities')
        raise FeFusionVprError(msg)
    correct = _correct_matrix(ids[:, None], positives)[:, 0]
    has_positive = np.array([truth.size > 0 for truth in positives], dtype=bool)
    retrievable = int(has_positive.sum())
    if retrievable == 0:
        msg = 'no query has a positive within the radius: the PR curve is undefined'
        raise FeFusionVprError(msg)
    order = np.argsort(-scores, kind='stable')
    true_positives = np.cumsum(correct[order])
    accepted = np.arange(1, ids.size + 1)
    # One point per distinct threshold: the last index of each run of equal scores.
    sorted_scores = scores[order]
    last_of_run = np.r_[sorted_scores[1:] != sorted_scores[:-1], True]
    precision = true_positives[last_of_run] / accepted[last_of_run]
    recall = true_positives[last_of_run] / retrievable
    with np.errstate(invalid='ignore', divide='ignore'):
        f1 = np.where(precision + recall > 0, 2 * precision * recall / (precision + recall), 0.0)
    best = int(np.argmax(f1))
    curve = PrecisionRecall(
        thresholds=sorted_scores[last_of_run], precision=precision, recall=recall,
        f1_max=float(f1[best]), f1_max_threshold=float(sorted_scores[last_of_run][best]),
        queries_without_positive=int((~has_positive).sum()))
    return replace(curve, recall_at_full_precision=curve.recall_at_precision(1.0),
                   recall_at_99_precision=curve.recall_at_precision(0.99))
