"""Place database: verification features saved, digest-checked, loaded and appended with the places."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fe_fusion_vpr_ros.atomic import current_version
from fe_fusion_vpr_ros.database import CorruptDatabaseError, DatabaseError, Place, PlaceDatabase
from fe_fusion_vpr_ros.verification import FeatureSet, PlaceFeatures

FINGERPRINT = '0123456789abcdef'
DIMENSION = 16
WIDTH, HEIGHT = 346, 260


def _features(seed: int, intensity: int, events: int) -> PlaceFeatures:
    """Random keypoints inside the image and random 256-bit descriptors (a format test, not ORB)."""
    rng = np.random.default_rng(seed)

    def feature_set(count: int) -> FeatureSet:
        keypoints = np.zeros((count, 6), dtype=np.float32)
        keypoints[:, 0] = rng.uniform(0, WIDTH - 1, count)
        keypoints[:, 1] = rng.uniform(0, HEIGHT - 1, count)
        keypoints[:, 2:] = rng.uniform(0, 30, (count, 4))
        return FeatureSet(keypoints, rng.integers(0, 256, (count, 32), dtype=np.uint8))

    return PlaceFeatures(width=WIDTH, height=HEIGHT, intensity=feature_set(intensity), events=feature_set(events),
                         intensity_dark=intensity == 0)


def _descriptors(count: int, seed: int = 0) -> np.ndarray:
    vectors = np.random.default_rng(seed).normal(size=(count, DIMENSION)).astype(np.float32)
    return vectors / np.linalg.norm(vectors, axis=1, keepdims=True)


def _places(count: int, first_ns: int = 0) -> list[Place]:
    return [Place(stamp_ns=first_ns + i * 1_000_000_000) for i in range(count)]


def _assert_same(actual: PlaceFeatures | None, expected: PlaceFeatures | None) -> None:
    if expected is None:
        assert actual is None
        return
    assert actual is not None
    assert (actual.width, actual.height, actual.intensity_dark) == (expected.width, expected.height,
                                                                     expected.intensity_dark)
    for name in ('intensity', 'events'):
        np.testing.assert_array_equal(getattr(actual, name).keypoints, getattr(expected, name).keypoints)
        np.testing.assert_array_equal(getattr(actual, name).descriptors, getattr(expected, name).descriptors)


def test_features_round_trip_through_save_and_load_keeping_places_without_features(tmp_path: Path) -> None:
    features = [_features(1, 120, 40), None, _features(2, 0, 75), _features(3, 5, 0)]
    database = PlaceDatabase.create(DIMENSION, FINGERPRINT)
    database.add(_descriptors(4), _places(4), features=features)
    assert database.places_with_features == 3
    version = database.save(tmp_path / 'map')
    manifest = json.loads((version / 'manifest.json').read_text())
    assert 'features.npz' in [entry['name'] for entry in manifest['files']]
    loaded = PlaceDatabase.load(tmp_path / 'map', model_fingerprint=FINGERPRINT, dimension=DIMENSION)
    for actual, expected in zip(loaded.features([0, 1, 2, 3]), features, strict=True):
        _assert_same(actual, expected)
    _assert_same(loaded.features([2])[0], features[2])


def test_a_map_without_features_writes_no_features_file_and_loads_with_none(tmp_path: Path) -> None:
    database = PlaceDatabase.create(DIMENSION, FINGERPRINT)
    database.add(_descriptors(3), _places(3))
    version = database.save(tmp_path / 'map')
    assert not (version / 'features.npz').exists()
    loaded = PlaceDatabase.load(tmp_path / 'map', model_fingerprint=FINGERPRINT, dimension=DIMENSION)
    assert loaded.features([0, 1, 2]) == [None, None, None]
    assert loaded.places_with_features == 0


def test_a_damaged_features_file_is_refused_naming_it(tmp_path: Path) -> None:
    database = PlaceDatabase.create(DIMENSION, FINGERPRINT)
    database.add(_descriptors(2), _places(2), features=[_features(4, 50, 50), None])
    database.save(tmp_path / 'map')
    path = current_version(tmp_path / 'map') / 'features.npz'
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(CorruptDatabaseError, match=r'features\.npz'):
        PlaceDatabase.load(tmp_path / 'map', model_fingerprint=FINGERPRINT, dimension=DIMENSION)
    path.unlink()
    with pytest.raises(CorruptDatabaseError, match=r'features\.npz: missing'):
        PlaceDatabase.load(tmp_path / 'map', model_fingerprint=FINGERPRINT, dimension=DIMENSION)


def test_append_and_index_rebuild_keep_each_place_with_its_features(tmp_path: Path) -> None:
    first = PlaceDatabase.create(DIMENSION, FINGERPRINT)
    first.add(_descriptors(2, seed=1), _places(2), features=[None, _features(5, 30, 0)])
    second = first.create_like()
    second.add(_descriptors(2, seed=2), _places(2, first_ns=10**10), features=[_features(6, 0, 30), None])
    first.append(second)
    first.rebuild_index('hnsw')
    expected = [None, _features(5, 30, 0), _features(6, 0, 30), None]
    for actual, wanted in zip(first.features(range(4)), expected, strict=True):
        _assert_same(actual, wanted)


def test_bad_feature_arguments_are_refused_before_anything_is_added() -> None:
    database = PlaceDatabase.create(DIMENSION, FINGERPRINT)
    with pytest.raises(DatabaseError, match='2 places but 1 feature entries'):
        database.add(_descriptors(2), _places(2), features=[None])
    with pytest.raises(DatabaseError, match='PlaceFeatures objects or None'):
        database.add(_descriptors(1), _places(1), features=['orb'])
    assert len(database) == 0
    with pytest.raises(DatabaseError, match=r'place ids \[0\] are not in this map of 0 places'):
        database.features([0])
