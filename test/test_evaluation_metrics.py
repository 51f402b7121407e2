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


def test_recall_over_every_query_counts_queries_without_a_positive_as_misses() -> None:
    # Four queries, one without any true place: 2 of the 3 judgeable are right at N=1,
    # and 2 of all 4 (VPR-methods-evaluation's denominator).
    positives = [np.array([0]), np.array([1]), np.array([2]), np.array([], dtype=np.int64)]
    predictions = np.array([[0, 5], [1, 6], [7, 2], [3, 4]])
    assert recall_at_n(predictions, positives, ns=(1, 2)) == pytest.approx({1: 2 / 3, 2: 1.0})
    assert recall_at_n(predictions, positives, ns=(1, 2), denominator='all') == pytest.approx({1: 0.5, 2: 0.75})
    with pytest.raises(FeFusionVprError, match='denominator must be one of with_positive, all'):
        recall_at_n(predictions, positives, denominator='every')


def test_recall_at_99_precision_allows_one_wrong_match_in_a_hundred() -> None:
    # 200 queries ranked by score: 150 right, then one wrong, then 49 right (150/151 and
    # 199/200 >= 99%), so 99% precision reaches recall 199/200 while 100% stops at 150/200.
    positives = [np.array([i]) for i in range(200)]
    top1 = np.arange(200)
    top1[150] = 999
    scores = np.linspace(1.0, 0.0, 200)
    curve = precision_recall(top1, scores, positives)
    assert curve.recall_at_full_precision == pytest.approx(150 / 200)
    assert curve.recall_at_99_precision == pytest.approx(199 / 200)
    top1[[150, 151, 152]] = 999  # 150/153 < 99%: from there on precision stays below 99%
    assert precision_recall(top1, scores, positives).recall_at_99_precision == pytest.approx(150 / 200)


def test_positives_at_utm_sized_coordinates_are_exact_to_the_decimetre() -> None:
    # A UTM easting/northing: float32 keeps 0.5 m steps at 5,000 km, which would put the
    # place 10.1 m away inside a 10 m ball (5000000.3 -> .5, 5000010.4 -> .5: 10.0 m).
    query = np.array([[500000.3, 5000000.3]])
    places = np.array([[500000.3, 5000010.2],    # 9.9 m north: a positive
                       [500000.3, 5000010.4],    # 10.1 m north: not one
                       [500010.35, 5000000.3],   # 10.05 m east: not one
                       [500007.3, 5000007.3]])   # 9.90 m diagonal: a positive
    found = positives_within(places, query, 10.0)
    np.testing.assert_array_equal(found[0], [0, 3])
    assert np.float32(5000010.4) - np.float32(5000000.3) == 10.0  # what float32 would have judged


def test_positives_far_from_the_origin_match_a_float64_brute_force() -> None:
    rng = np.random.default_rng(3)
    origin = np.array([500000.0, 5000000.0, 20.0])
    database = origin + rng.uniform(0, 300, size=(500, 3))
    queries = origin + rng.uniform(0, 300, size=(80, 3))
    found = positives_within(database, queries, 25.0)
    for got, want in zip(found, _brute_positives(database, queries, 25.0), strict=True):
        np.testing.assert_array_equal(got, want)
