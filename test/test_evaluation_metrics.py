"""Metrics against brute-force references on random, tie-rich inputs."""

from __future__ import annotations

import numpy as np
import pytest

from fe_fusion_vpr_ros.errors import FeFusionVprError
from fe_fusion_vpr_ros.evaluation import positives_within, precision_recall, recall_at_n


def _brute_positives(database: np.ndarray, queries: np.ndarray, radius: float) -> list[np.ndarray]:
    distances = np.linalg.norm(queries[:, None, :] - database[None, :, :], axis=2)
    return [np.flatnonzero(row <= radius) for row in distances]


def test_positives_match_brute_force_including_the_boundary() -> None:
    rng = np.random.default_rng(0)
    database = rng.uniform(0, 500, size=(400, 2)).astype(np.float32)
    queries = rng.uniform(0, 500, size=(50, 2)).astype(np.float32)
    queries[0] = database[3] + np.array([25.0, 0.0], dtype=np.float32)  # exactly at the radius
    found = positives_within(database, queries, 25.0)
    expected = _brute_positives(database.astype(np.float64), queries.astype(np.float64), 25.0)
    assert 3 in found[0]
    for got, want in zip(found, expected, strict=True):
        np.testing.assert_array_equal(got, want)


def test_recall_at_n_matches_a_per_query_loop() -> None:
    rng = np.random.default_rng(1)
    positives = [rng.choice(100, size=rng.integers(0, 4), replace=False) for _ in range(200)]
    predictions = rng.integers(-1, 100, size=(200, 10))
    recalls = recall_at_n(predictions, positives, ns=(1, 3, 10))
    keep = [i for i, truth in enumerate(positives) if truth.size]
    for n, value in recalls.items():
        expected = np.mean([np.isin(predictions[i, :n], positives[i]).any() for i in keep])
        assert value == pytest.approx(expected)


def test_precision_recall_matches_threshold_sweep_and_f1_max() -> None:
    rng = np.random.default_rng(2)
    positives = [np.array([i]) if i % 7 else np.array([], dtype=np.int64) for i in range(300)]
    top1 = np.where(rng.random(300) < 0.6, np.arange(300), rng.integers(0, 300, 300))
    scores = np.round(rng.random(300), 2)  # many ties
    curve = precision_recall(top1, scores, positives)
    correct = np.array([top1[i] in positives[i] for i in range(300)])
    retrievable = sum(truth.size > 0 for truth in positives)
    best_f1 = 0.0
    for threshold, precision, recall in zip(curve.thresholds, curve.precision, curve.recall, strict=True):
        accepted = scores >= threshold
        tp = (correct & accepted).sum()
        assert precision == pytest.approx(tp / accepted.sum())
        assert recall == pytest.approx(tp / retrievable)
        if tp:
            best_f1 = max(best_f1, 2 * precision * recall / (precision + recall))
    assert curve.f1_max == pytest.approx(best_f1)
    assert curve.queries_without_positive == 300 - retrievable
    assert np.all(np.diff(curve.recall) >= 0)


def test_bad_inputs_are_named() -> None:
    with pytest.raises(FeFusionVprError, match='map_positions'):
        positives_within(np.zeros((3, 5)), np.zeros((1, 2)), 10.0)
    with pytest.raises(FeFusionVprError, match='radius'):
        positives_within(np.zeros((3, 2)), np.zeros((1, 2)), 0.0)
    with pytest.raises(FeFusionVprError, match='one row per query'):
        recall_at_n(np.zeros((2, 3)), [np.array([0])])
    with pytest.raises(FeFusionVprError, match='no query has a positive'):
        recall_at_n(np.zeros((1, 3)), [np.array([], dtype=np.int64)])


def test_recall_at_full_precision_is_the_recall_before_the_first_wrong_accepted_match() -> None:
    positives = [np.array([i]) for i in range(6)]
    top1 = np.array([0, 1, 9, 3, 4, 9])  # queries 2 and 5 are wrong
    scores = np.array([0.9, 0.8, 0.5, 0.7, 0.4, 0.3])
    # Sorted by score: 0 (ok), 1 (ok), 3 (ok), 2 (wrong), ...: 3 of 6 before the first error.
    assert precision_recall(top1, scores, positives).recall_at_full_precision == pytest.approx(0.5)
    assert precision_recall(top1, -scores, positives).recall_at_full_precision == 0.0
