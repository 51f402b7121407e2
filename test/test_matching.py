"""The SAD baseline and sequence matching, against definitions written out longhand here."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fe_fusion_vpr_ros.errors import ConfigError, FeFusionVprError
from fe_fusion_vpr_ros.matching import (
    LiveSequenceMatcher,
    SequenceSettings,
    match_sequences,
    sad_differences,
    sad_thumbnail,
    sad_thumbnails,
    traverse_labels,
)


def test_a_thumbnail_normalises_each_8x8_patch_to_zero_mean_and_unit_deviation() -> None:
    # A 64x48 frame is its own thumbnail (area resize to the same size is the identity).
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, size=(48, 64)).astype(np.uint8)
    thumbnail = sad_thumbnail(frame)
    assert thumbnail.shape == (48, 64) and thumbnail.dtype == np.float32
    patch = frame[8:16, 24:32].astype(np.float64)
    expected = (patch - patch.mean()) / patch.std()
    np.testing.assert_allclose(thumbnail[8:16, 24:32], expected, atol=1e-4)


def test_a_thumbnail_ignores_brightness_and_contrast_and_flat_patches_are_zero() -> None:
    rng = np.random.default_rng(1)
    day = rng.uniform(0.2, 0.8, size=(96, 128))
    dusk = 0.25 * day + 0.05  # darker, lower contrast, same scene
    np.testing.assert_allclose(sad_thumbnail(day), sad_thumbnail(dusk), atol=1e-3)
    assert not sad_thumbnail(np.full((260, 346), 17, dtype=np.uint8)).any()


def test_a_thumbnail_is_the_area_average_of_the_frame() -> None:
    # 2x the thumbnail size: each thumbnail pixel is the mean of a 2x2 block (area interpolation).
    rng = np.random.default_rng(2)
    frame = rng.uniform(size=(96, 128)).astype(np.float32)
    blocks = frame.reshape(48, 2, 64, 2).mean(axis=(1, 3))
    np.testing.assert_allclose(sad_thumbnail(frame), sad_thumbnail(blocks), atol=1e-4)


def test_sad_differences_are_mean_absolute_differences() -> None:
    rng = np.random.default_rng(3)
    queries = sad_thumbnails([rng.uniform(size=(60, 80)) for _ in range(3)])
    places = sad_thumbnails([rng.uniform(size=(60, 80)) for _ in range(4)])
    expected = [[np.abs(q.astype(np.float64) - p).mean() for p in places] for q in queries]
    np.testing.assert_allclose(sad_differences(queries, places), expected, rtol=1e-5)
    assert sad_differences(places[:1], places[:1])[0, 0] == pytest.approx(0.0, abs=1e-6)


def test_sad_refuses_what_is_not_a_frame_or_a_thumbnail() -> None:
    with pytest.raises(FeFusionVprError, match='2-D grayscale'):
        sad_thumbnail(np.zeros((4, 4, 3)))
    with pytest.raises(FeFusionVprError, match='3072 values'):
        sad_differences(np.zeros((2, 100)), np.zeros((2, 3072)))


def _longhand(differences: np.ndarray, length: int, slopes: list[float], map_labels: list[int],
              query_labels: list[int]) -> np.ndarray:
    """The definition, one term at a time."""
    queries, places = differences.shape
    out = np.zeros((queries, places))
    for i in range(queries):
        start = min(q for q in range(i + 1) if all(query_labels[r] == query_labels[i] for r in range(q, i + 1)))
        steps = min(length, i - start + 1)
        for j in range(places):
            best = math.inf
            for v in slopes:
                total = 0.0
                for t in range(steps):
                    p = int(np.rint(j - v * t))
                    if 0 <= p < places and map_labels[p] == map_labels[j]:
                        total += differences[i - t, p]
                    else:
                        total += differences[i - t].mean()
                best = min(best, total / steps)
            out[i, j] = best
    return out


def test_sequence_differences_follow_the_definition_across_traverses() -> None:
    rng = np.random.default_rng(4)
    differences = rng.uniform(size=(9, 12)).astype(np.float32)
    settings = SequenceSettings(length=4, min_slope=0.8, max_slope=1.25)
    map_labels = traverse_labels(['a'] * 7 + ['b'] * 5)
    query_labels = traverse_labels(['q1'] * 5 + ['q2'] * 4)
    matches = match_sequences(differences, settings, map_traverses=map_labels, query_traverses=query_labels)
    expected = _longhand(differences, 4, list(settings.slopes), list(map_labels), list(query_labels))
    np.testing.assert_allclose(matches.differences, expected, rtol=1e-5)
    assert list(matches.lengths) == [1, 2, 3, 4, 4, 1, 2, 3, 4]


def test_slopes_part_by_at_most_one_place_and_include_reverse_travel() -> None:
    slopes = SequenceSettings(length=10).slopes
    forward = slopes[slopes > 0]
    assert forward[0] == pytest.approx(0.8) and forward[-1] == pytest.approx(1.25)
    assert np.diff(forward).max() * 9 <= 1.0 + 1e-9
    np.testing.assert_allclose(slopes[slopes < 0], -forward[::-1])
    assert list(SequenceSettings(length=1).slopes) == [0.8, -0.8]
    assert (SequenceSettings(length=5, reverse=False).slopes > 0).all()


def _route(places: int, queries: int, *, reverse: bool, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A noisy difference matrix with the true matches on a line (forward or backward)."""
    truth = np.arange(queries) + 5
    if reverse:
        truth = places - 6 - np.arange(queries)
    differences = rng.uniform(0.4, 1.0, size=(queries, places))
    differences[np.arange(queries), truth] = 0.45  # alone, the true place is often not the best one
    return differences, truth


@pytest.mark.parametrize('reverse', [False, True])
def test_sequences_recover_matches_that_single_frames_miss(reverse: bool) -> None:
    rng = np.random.default_rng(5)
    differences, truth = _route(80, 40, reverse=reverse, rng=rng)
    single = differences.argmin(axis=1)
    matches = match_sequences(differences, SequenceSettings(length=10))
    ids, _ = matches.ranked(1)
    settled = np.arange(40) >= 9  # a full-length line exists
    assert (single[settled] == truth[settled]).mean() < 0.5
    assert (ids[settled, 0] == truth[settled]).mean() == 1.0
    assert np.sign(matches.slopes[39, truth[39]]) == (-1 if reverse else 1)
    only_forward = match_sequences(differences, SequenceSettings(length=10, reverse=False))
    assert ((only_forward.ranked(1)[0][settled, 0] == truth[settled]).mean() == 1.0) != reverse


def test_length_one_is_single_frame_matching() -> None:
    rng = np.random.default_rng(6)
    differences = rng.uniform(size=(6, 9)).astype(np.float32)
    np.testing.assert_allclose(match_sequences(differences, SequenceSettings(length=1)).differences, differences)


@pytest.mark.parametrize('changes', [{'length': 0}, {'length': -3}, {'length': 2.5}, {'min_slope': 0.0},
                                     {'min_slope': 2.0, 'max_slope': 1.0}])
def test_bad_sequence_settings_are_refused(changes: dict) -> None:
    with pytest.raises(ConfigError):
        SequenceSettings(**changes)


def _noisy_descriptors(places: int, queries: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    reference = rng.normal(size=(places, 24))
    reference /= np.linalg.norm(reference, axis=1, keepdims=True)
    truth = np.arange(queries) + 3
    query = reference[truth] + rng.normal(scale=0.6, size=(queries, 24))
    query /= np.linalg.norm(query, axis=1, keepdims=True)
    return reference.astype(np.float32), query.astype(np.float32)


def _run_live(reference: np.ndarray, queries: np.ndarray, settings: SequenceSettings, top: int,
              traverses: np.ndarray) -> list:
    matcher = LiveSequenceMatcher(settings)
    out = []
    for query in queries:
        single = np.argsort(1 - reference @ query, kind='stable')[:top]
        out.append(matcher.match(query, single, vectors=lambda ids: reference[ids], map_traverses=traverses,
                                 mean_descriptor=reference.mean(axis=0), k=5))
    return out


def test_live_sequences_equal_offline_ones_when_every_place_is_a_candidate() -> None:
    rng = np.random.default_rng(7)
    reference, queries = _noisy_descriptors(30, 12, rng)
    traverses = traverse_labels(['a'] * 18 + ['b'] * 12)
    settings = SequenceSettings(length=5)
    offline = match_sequences(1 - queries @ reference.T, settings, map_traverses=traverses)
    for index, live in enumerate(_run_live(reference, queries, settings, 30, traverses)):
        ids, differences = offline.ranked(5)
        np.testing.assert_array_equal(live.ids, ids[index])
        np.testing.assert_allclose(live.differences, differences[index], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(live.frame_differences, 1 - reference[live.ids] @ queries[index], atol=1e-5)
        assert live.length == min(5, index + 1)


def test_live_sequences_find_the_true_place_from_a_small_top_k() -> None:
    rng = np.random.default_rng(8)
    reference, queries = _noisy_descriptors(400, 40, rng)
    truth = np.arange(40) + 3
    live = _run_live(reference, queries, SequenceSettings(length=10), 5, np.zeros(400, dtype=np.int64))
    single_top1 = np.array([np.argmax(reference @ q) for q in queries])
    sequence_top1 = np.array([result.ids[0] for result in live])
    settled = slice(9, None)
    assert (single_top1[settled] == truth[settled]).mean() < 0.8
    assert (sequence_top1[settled] == truth[settled]).mean() == 1.0
    assert max(result.scored_places for result in live) < 400  # a band, not the whole map


def test_live_sequences_return_only_eligible_places() -> None:
    rng = np.random.default_rng(9)
    reference, queries = _noisy_descriptors(50, 8, rng)
    eligible = np.arange(50) % 2 == 0
    matcher = LiveSequenceMatcher(SequenceSettings(length=4))
    for query in queries:
        result = matcher.match(query, np.flatnonzero(eligible)[:5], vectors=lambda ids: reference[ids],
                               map_traverses=np.zeros(50, dtype=np.int64), mean_descriptor=reference.mean(axis=0),
                               k=5, eligible=eligible)
        assert eligible[result.ids].all()
    matcher.reset()
    assert matcher.history_length == 0


def test_a_gap_in_time_or_a_stamp_stepping_back_ends_a_traverse() -> None:
    second = 1_000_000_000
    stamps = np.array([0, 1, 2, 14, 15, 3, 4]) * second  # 12 s gap, then a bag played again
    labels = traverse_labels(['bag'] * 7, stamps, 10 * second)
    assert labels.tolist() == [0, 0, 0, 1, 1, 2, 2]
    assert traverse_labels(['bag'] * 7).tolist() == [0] * 7  # without stamps: sources only
    assert traverse_labels(['a', 'a', 'b'], [0, 11 * second, 12 * second], 10 * second).tolist() == [0, 1, 2]
    with pytest.raises(FeFusionVprError, match='2 stamps for 3 items'):
        traverse_labels(['a'] * 3, [0, 1], 10)


def test_live_sequences_restart_after_a_gap_and_match_the_offline_traverses() -> None:
    rng = np.random.default_rng(9)
    reference, queries = _noisy_descriptors(30, 12, rng)
    settings = SequenceSettings(length=5, max_gap_s=10.0)
    stamps = np.concatenate([np.arange(6), 40 + np.arange(6)]) * 1_000_000_000  # a 35 s pause after query 5
    query_traverses = traverse_labels(['query'] * 12, stamps, settings.max_gap_ns)
    offline = match_sequences(1 - queries @ reference.T, settings, query_traverses=query_traverses)
    matcher = LiveSequenceMatcher(settings)
    ids, differences = offline.ranked(5)
    for index, (query, stamp) in enumerate(zip(queries, stamps, strict=True)):
        live = matcher.match(query, np.arange(30), vectors=lambda wanted: reference[wanted],
                             map_traverses=np.zeros(30, dtype=np.int64), mean_descriptor=reference.mean(axis=0),
                             k=5, stamp_ns=int(stamp))
        assert live.length == min(5, index % 6 + 1)  # the pause starts the sequence again
        np.testing.assert_array_equal(live.ids, ids[index])
        np.testing.assert_allclose(live.differences, differences[index], rtol=1e-5, atol=1e-6)
