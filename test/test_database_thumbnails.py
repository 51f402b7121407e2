"""SAD thumbnails kept in a map: saved, loaded and checked with the rest of it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fe_fusion_vpr_ros.database import CorruptDatabaseError, DatabaseError, IndexSpec, Place, PlaceDatabase
from fe_fusion_vpr_ros.database.manifest import MANIFEST_NAME, Manifest, file_digest
from fe_fusion_vpr_ros.matching import THUMBNAIL_DIM, sad_thumbnail

FINGERPRINT = 'fedcba9876543210'


def _frames(count: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, size=(60, 80)).astype(np.uint8) for _ in range(count)]


def _map(count: int = 5, *, with_thumbnails: bool = True) -> tuple[PlaceDatabase, np.ndarray]:
    database = PlaceDatabase.create(16, FINGERPRINT)
    rng = np.random.default_rng(1)
    thumbnails = np.stack([sad_thumbnail(frame).reshape(-1) for frame in _frames(count, 2)])
    database.add(rng.normal(size=(count, 16)).astype(np.float32), [Place(stamp_ns=i) for i in range(count)],
                 thumbnails=thumbnails if with_thumbnails else None)
    return database, thumbnails


def test_thumbnails_survive_save_and_load_and_append(tmp_path: Path) -> None:
    database, thumbnails = _map()
    other, _ = _map(2, with_thumbnails=False)
    database.append(other)
    loaded = PlaceDatabase.load(database.save(tmp_path / 'map').parent, model_fingerprint=FINGERPRINT, dimension=16)
    assert loaded.places_with_thumbnails == 5
    np.testing.assert_array_equal(loaded.thumbnails([4, 0]), thumbnails[[4, 0]])
    with pytest.raises(DatabaseError, match=r'2 of the 3 places .* build-map --thumbnails'):
        loaded.thumbnails([0, 5, 6])
    # The stored descriptors read back for whole-matrix matchers are the (normalised) ones added.
    assert loaded.descriptors().shape == (7, 16)
    np.testing.assert_allclose(np.linalg.norm(loaded.descriptors(), axis=1), 1.0, rtol=1e-5)


def test_a_map_without_thumbnails_writes_no_thumbnail_file(tmp_path: Path) -> None:
    database, _ = _map(with_thumbnails=False)
    version = database.save(tmp_path / 'map')
    assert not (version / 'thumbnails.npz').exists()
    assert PlaceDatabase.load(tmp_path / 'map', model_fingerprint=None, dimension=None).places_with_thumbnails == 0


def test_a_thumbnail_of_the_wrong_size_is_refused_at_add() -> None:
    database = PlaceDatabase.create(16, FINGERPRINT)
    with pytest.raises(DatabaseError, match=f'{THUMBNAIL_DIM} finite values'):
        database.add(np.ones((1, 16), np.float32), [Place(stamp_ns=1)], thumbnails=[np.zeros(100)])


def test_forged_thumbnails_that_pass_the_digests_are_refused_at_load(tmp_path: Path) -> None:
    database, _ = _map()
    version = database.save(tmp_path / 'map')
    with open(version / 'thumbnails.npz', 'wb') as stream:  # ids beyond the map, resealed in the manifest
        np.savez(stream, ids=np.array([0, 99], dtype=np.int64), values=np.zeros((2, THUMBNAIL_DIM), np.float32))
    manifest_path = version / MANIFEST_NAME
    manifest = Manifest.from_json(manifest_path.read_text(), source=manifest_path)
    names = [digest.name for digest in manifest.files]
    resealed = manifest.with_files(tuple(file_digest(version / name) for name in names))
    manifest_path.write_text(resealed.to_json())
    assert json.loads(manifest_path.read_text())['place_count'] == 5
    with pytest.raises(CorruptDatabaseError, match=r'thumbnails\.npz: expected unique int64 place ids below 5'):
        PlaceDatabase.load(tmp_path / 'map', model_fingerprint=FINGERPRINT, dimension=16)


def test_descriptors_by_id_are_the_indexed_vectors_and_compressed_indexes_refuse() -> None:
    database, _ = _map(6)
    every = database.descriptors()
    np.testing.assert_array_equal(database.descriptors([5, 1, 1]), every[[5, 1, 1]])
    with pytest.raises(DatabaseError, match=r'\[6\] are not in this map of 6 places'):
        database.descriptors([6])
    rng = np.random.default_rng(3)
    training = rng.normal(size=(200, 16)).astype(np.float32)
    compressed = PlaceDatabase.create(16, FINGERPRINT, IndexSpec('hnsw', {'m': 16, 'pca_dim': 8}),
                                      training_descriptors=training)
    compressed.add(training[:3], [Place(stamp_ns=i) for i in range(3)])
    with pytest.raises(DatabaseError, match='does not keep the full vectors'):
        compressed.descriptors([0])
