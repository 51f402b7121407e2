"""Place database: build, search, save, load, append; every input refused with a clear error."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fe_fusion_vpr_ros.cli import main as cli_main
from fe_fusion_vpr_ros.database import (
    INDEX_TYPES,
    DatabaseError,
    IncompatibleDatabaseError,
    IndexSpec,
    Place,
    PlaceDatabase,
    TemporalExclusion,
)
from fe_fusion_vpr_ros.testing.synthetic_routes import synthetic_route

FINGERPRINT = '0123456789abcdef'
DIMENSION = 64
SPECS = {
    'exact': IndexSpec('exact'),
    'hnsw': IndexSpec('hnsw', {'m': 16}),
    'ivfpq': IndexSpec('ivfpq', {'nlist': 8, 'pq_m': 16, 'nbits': 4, 'nprobe': 8}),
    'hnsw-pca': IndexSpec('hnsw', {'m': 16, 'pca_dim': 32}),
    'ivfpq-pca-rerank': IndexSpec('ivfpq', {'nlist': 8, 'pq_m': 16, 'nbits': 4, 'pca_dim': 32, 'rerank': 16}),
}


def _places(count: int, start_ns: int = 1_700_000_000_000_000_000, sequence: str = 'daytime') -> list[Place]:
    """Places 40 ms apart, alternating full and unknown metadata."""
    places = []
    for i in range(count):
        if i % 2:
            places.append(Place(stamp_ns=start_ns + i * 40_000_000))
        else:
            places.append(Place(stamp_ns=start_ns + i * 40_000_000, source_bag='run.mcap',
                                topic='/dvs/image_raw', sequence=sequence, position=(i * 0.5, 1.0, 0.0),
                                orientation=(0.0, 0.0, 0.6, 0.8), latitude=-27.47, longitude=153.02,
                                altitude=12.5))
    return places


@pytest.fixture(scope='module')
def route():
    return synthetic_route(1200, DIMENSION, 40, seed=3)


def _build(route, spec: IndexSpec) -> PlaceDatabase:
    database = PlaceDatabase.create(DIMENSION, FINGERPRINT, spec, training_descriptors=route.map_descriptors)
    ids = database.add(route.map_descriptors, _places(len(route.map_descriptors)))
    np.testing.assert_array_equal(ids, np.arange(len(route.map_descriptors)))
    return database


@pytest.mark.parametrize('name', sorted(SPECS))
def test_round_trip_keeps_results_and_metadata(route, tmp_path: Path, name: str) -> None:
    database = _build(route, SPECS[name])
    exclusion = TemporalExclusion(window_ns=2_000_000_000)
    stamps = database.stamps_ns[route.query_places]
    before = database.search(route.query_descriptors, 10, exclusion=exclusion, query_stamps_ns=stamps)
    version = database.save(tmp_path / 'map')
    assert version.parent == tmp_path / 'map'
    loaded = PlaceDatabase.load(tmp_path / 'map', model_fingerprint=FINGERPRINT, dimension=DIMENSION)
    assert len(loaded) == len(database)
    assert loaded.index_spec == SPECS[name]
    after = loaded.search(route.query_descriptors, 10, exclusion=exclusion, query_stamps_ns=stamps)
    for expected, actual in zip(before, after, strict=True):
        np.testing.assert_array_equal(expected.ids, actual.ids)
        np.testing.assert_allclose(expected.similarities, actual.similarities, rtol=1e-6)
    assert loaded.places([0, 1, 7]) == database.places([0, 1, 7]) == [*_places(8)[0:2], _places(8)[7]]
    assert loaded.places([1])[0].position is None  # unknown stays NULL, not 0


def test_exact_search_finds_each_revisit_with_cosine_similarity(route) -> None:
    database = _build(route, SPECS['exact'])
    results = database.search(route.query_descriptors * 3.0, 1)  # scale must not matter
    found = np.array([result.ids[0] for result in results])
    assert np.mean(np.abs(found - route.query_places) <= 2) >= 0.95
    expected = np.einsum('ij,ij->i', route.query_descriptors, route.map_descriptors[found])
    np.testing.assert_allclose([r.similarities[0] for r in results], expected, rtol=1e-5)


def test_min_similarity_drops_weak_matches(route) -> None:
    database = _build(route, SPECS['exact'])
    result = database.search(route.query_descriptors[0], 50, min_similarity=0.6)[0]
    assert 0 < len(result.ids) < 50
    assert np.all(result.similarities >= 0.6)
    assert np.all(np.diff(result.similarities) <= 0)


@pytest.mark.parametrize('name', ['exact', 'hnsw', 'ivfpq', 'ivfpq-pca-rerank'])
def test_append_keeps_order_ids_and_metadata(route, tmp_path: Path, name: str) -> None:
    first = _build(route, SPECS[name])
    second = first.create_like()
    later = _places(100, start_ns=1_800_000_000_000_000_000, sequence='sunset')
    second.add(route.query_descriptors[:40].repeat(3, axis=0)[:100], later)
    ids = first.append(second)
    np.testing.assert_array_equal(ids, np.arange(1200, 1300))
    assert first.places([1200, 1299]) == [later[0], later[99]]
    match = first.search(route.query_descriptors[5], 1, exclusion=TemporalExclusion(
        newer_than_ns=1_799_000_000_000_000_000))[0]
    assert match.ids[0] < 1200
    newest = first.search(route.query_descriptors[5], 1)[0]
    assert newest.ids[0] >= 1200
    first.save(tmp_path / 'merged')
    assert len(PlaceDatabase.load(tmp_path / 'merged', model_fingerprint=FINGERPRINT, dimension=None)) == 1300


def test_append_refuses_other_model_or_training(route) -> None:
    database = _build(route, SPECS['ivfpq'])
    other_model = PlaceDatabase.create(DIMENSION, 'feedfacefeedface')
    with pytest.raises(IncompatibleDatabaseError, match=r'fingerprint.*0123456789abcdef.*feedfacefeedface'):
        PlaceDatabase.create(DIMENSION, FINGERPRINT).append(other_model)
    retrained = PlaceDatabase.create(DIMENSION, FINGERPRINT, SPECS['ivfpq'],
                                     training_descriptors=route.map_descriptors[:400] ** 3)
    with pytest.raises(IncompatibleDatabaseError, match='training digest'):
        database.append(retrained)
    with pytest.raises(DatabaseError, match='itself'):
        database.append(database)


def test_descriptor_inputs_are_checked_before_faiss(route) -> None:
    database = _build(route, SPECS['exact'])
    with pytest.raises(IncompatibleDatabaseError, match=r'dimension 64.*got 32'):
        database.search(np.ones((2, 32), np.float32))
    with pytest.raises(IncompatibleDatabaseError, match=r'dimension 64.*got 65'):
        database.add(np.ones((1, 65), np.float32), _places(1))
    with pytest.raises(DatabaseError, match=r'floating-point.*int64'):
        database.add(np.ones((1, 64), np.int64), _places(1))
    with pytest.raises(DatabaseError, match='zero or not finite'):
        database.add(np.full((1, 64), np.nan, np.float32), _places(1))
    with pytest.raises(DatabaseError, match='zero or not finite'):
        database.search(np.zeros(64, np.float32))
    with pytest.raises(DatabaseError, match='2 descriptors but 1 places'):
        database.add(np.ones((2, 64), np.float32), _places(1))
    with pytest.raises(DatabaseError, match='k must be'):
        database.search(route.query_descriptors, 0)
    with pytest.raises(DatabaseError, match='query_stamps_ns'):
        database.search(route.query_descriptors, 3, exclusion=TemporalExclusion(window_ns=1))
    assert len(database) == 1200  # nothing half-added


def test_place_metadata_is_validated() -> None:
    with pytest.raises(DatabaseError, match='stamp_ns'):
        Place(stamp_ns=1.5)
    with pytest.raises(DatabaseError, match='unit quaternion'):
        Place(stamp_ns=0, orientation=(0, 0, 0, 2))
    with pytest.raises(DatabaseError, match='latitude'):
        Place(stamp_ns=0, latitude=95.0, longitude=0.0)
    with pytest.raises(DatabaseError, match='together'):
        Place(stamp_ns=0, latitude=10.0)
    with pytest.raises(DatabaseError, match='position'):
        Place(stamp_ns=0, position=(0.0, float('inf'), 0.0))
    database = PlaceDatabase.create(4, FINGERPRINT)
    with pytest.raises(DatabaseError, match='unknown place id'):
        database.places([0])


def test_index_registry_lists_valid_choices(route) -> None:
    with pytest.raises(DatabaseError, match='exact, hnsw, ivfpq'):
        PlaceDatabase.create(DIMENSION, FINGERPRINT, 'annoy')
    with pytest.raises(DatabaseError, match='valid parameters: ef_construction, ef_search, m, pca_dim'):
        IndexSpec('hnsw', {'M': 8})
    with pytest.raises(DatabaseError, match=r'needs training.*at least 1024'):
        PlaceDatabase.create(DIMENSION, FINGERPRINT, 'ivfpq')
    with pytest.raises(DatabaseError, match='pq_m 7 must divide'):
        PlaceDatabase.create(DIMENSION, FINGERPRINT, IndexSpec('ivfpq', {'pq_m': 7}))
    with pytest.raises(DatabaseError, match='8-128 lowercase hex'):
        PlaceDatabase.create(DIMENSION, 'not-a-fingerprint')
    database = _build(route, SPECS['hnsw'])
    database.set_search_params(ef_search=16)
    assert database.index_spec.params['ef_search'] == 16
    with pytest.raises(DatabaseError, match='cannot change after building'):
        database.set_search_params(m=8)
    assert set(INDEX_TYPES) == {'exact', 'hnsw', 'ivfpq'}


def test_db_info_command(route, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _build(route, SPECS['hnsw']).save(tmp_path / 'map')
    assert cli_main(['db-info', str(tmp_path / 'map'), '--verify']) == 0
    out = capsys.readouterr().out
    assert 'places           1200' in out and 'HNSW16,Flat' in out and FINGERPRINT in out
    assert 'verified' in out
    assert cli_main(['db-info', str(tmp_path / 'missing')]) == 2
    assert 'no place database' in capsys.readouterr().err


def test_pca_keeps_only_the_projection(route) -> None:
    """FAISS's PCA training basis is dropped: only the 32 x 64 projection is kept and saved."""
    import faiss

    database = _build(route, SPECS['hnsw-pca'])
    pca = faiss.downcast_VectorTransform(faiss.downcast_index(database._index).chain.at(0))
    assert isinstance(pca, faiss.PCAMatrix)
    assert pca.PCAMat.size() == 0 and pca.A.size() == 32 * DIMENSION
