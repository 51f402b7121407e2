"""Search semantics: exclusion before top-k (against a numpy brute force), recall of approximate indexes."""

from __future__ import annotations

import numpy as np
import pytest

from fe_fusion_vpr_ros.database import DatabaseError, IndexSpec, Place, PlaceDatabase, TemporalExclusion
from fe_fusion_vpr_ros.database.exclusion import eligible_mask
from fe_fusion_vpr_ros.testing.synthetic_routes import synthetic_route

FINGERPRINT = '5eed5eed5eed5eed'
SECOND = 1_000_000_000


def _brute_force(database_vectors: np.ndarray, query: np.ndarray, eligible: np.ndarray, k: int):
    """Reference: similarities of eligible places only, top k (ties broken by id)."""
    similarities = database_vectors @ query
    candidates = np.flatnonzero(eligible)
    order = np.lexsort((candidates, -similarities[candidates]))[:k]
    return candidates[order], similarities[candidates[order]]


def _database(vectors: np.ndarray, stamps: np.ndarray, spec: IndexSpec | str = 'exact') -> PlaceDatabase:
    database = PlaceDatabase.create(vectors.shape[1], FINGERPRINT, spec, training_descriptors=vectors)
    database.add(vectors, [Place(stamp_ns=int(s)) for s in stamps])
    return database


@pytest.fixture(scope='module')
def route():
    return synthetic_route(3000, 48, 60, seed=8)


@pytest.mark.parametrize('stamp_order', ['sorted', 'shuffled'])
@pytest.mark.parametrize('exclusion', [
    TemporalExclusion(newer_than_ns=1500 * SECOND),
    TemporalExclusion(window_ns=30 * SECOND),
    TemporalExclusion(newer_than_ns=2000 * SECOND, window_ns=120 * SECOND),
    TemporalExclusion(newer_than_ns=-1),  # excludes everything
], ids=['newer', 'window', 'both', 'all'])
def test_exclusion_matches_brute_force(route, stamp_order: str, exclusion: TemporalExclusion) -> None:
    """Range selectors (stamps in id order) and bitmaps (any order) both equal the reference."""
    stamps = np.arange(3000, dtype=np.int64) * SECOND
    if stamp_order == 'shuffled':
        stamps = np.random.default_rng(1).permutation(stamps)
    database = _database(route.map_descriptors, stamps)
    assert database._stamps.is_sorted == (stamp_order == 'sorted')
    query_stamps = stamps[route.query_places]
    results = database.search(route.query_descriptors, 10, exclusion=exclusion, query_stamps_ns=query_stamps)
    for query, stamp, result in zip(route.query_descriptors, query_stamps, results, strict=True):
        eligible = eligible_mask(stamps, exclusion, int(stamp))
        expected_ids, expected_similarities = _brute_force(route.map_descriptors, query, eligible, 10)
        np.testing.assert_allclose(result.similarities, expected_similarities, rtol=1e-5, atol=1e-6)
        assert set(result.ids) == set(expected_ids) or np.allclose(
            np.sort(route.map_descriptors[result.ids] @ query), np.sort(expected_similarities), atol=1e-6)
        assert np.all(eligible[result.ids])
        np.testing.assert_array_equal(result.stamps_ns, stamps[result.ids])


@pytest.mark.parametrize('spec', ['exact', IndexSpec('hnsw', {'m': 16, 'ef_search': 64}),
                                  IndexSpec('ivfpq', {'nlist': 8, 'pq_m': 12, 'nbits': 4, 'nprobe': 8})],
                         ids=['exact', 'hnsw', 'ivfpq'])
def test_recent_frames_do_not_consume_top_k(route, spec) -> None:
    """A robot standing still adds 200 near-copies of the query: all must be skipped, k filled."""
    rng = np.random.default_rng(4)
    query = route.query_descriptors[7]
    standing = query + 0.01 * rng.standard_normal((200, 48)).astype(np.float32)
    vectors = np.concatenate([route.map_descriptors, standing])
    stamps = np.arange(len(vectors), dtype=np.int64) * SECOND
    database = _database(vectors, stamps, spec)
    query_stamp = int(stamps[-1]) + SECOND
    # Post-filtering a plain top-k would leave nothing: every top-50 hit is a recent frame.
    assert np.all(database.search(query, 50)[0].ids >= 3000)
    exclusion = TemporalExclusion(window_ns=300 * SECOND)
    result = database.search(query, 5, exclusion=exclusion, query_stamps_ns=[query_stamp])[0]
    assert len(result.ids) == 5 and np.all(result.ids < 3000)
    expected, _ = _brute_force(vectors, query / np.linalg.norm(query),
                               eligible_mask(stamps, exclusion, query_stamp), 5)
    if spec == 'exact':
        assert set(result.ids) == set(expected)
    assert np.min(np.abs(expected - result.ids[0])) <= 5  # the best match is a true neighbour


def test_exclusion_rejects_negative_window() -> None:
    with pytest.raises(DatabaseError, match='window_ns'):
        TemporalExclusion(window_ns=-5)


def test_search_on_empty_database_returns_nothing() -> None:
    database = PlaceDatabase.create(8, FINGERPRINT, 'hnsw')
    result = database.search(np.ones((2, 8), np.float32), 3, exclusion=TemporalExclusion(newer_than_ns=0))
    assert [len(r.ids) for r in result] == [0, 0]


@pytest.mark.parametrize(('spec', 'minimum_recall'), [
    (IndexSpec('hnsw', {'m': 16, 'ef_search': 96}), 0.95),
    (IndexSpec('hnsw', {'m': 16, 'ef_search': 96, 'pca_dim': 64}), 0.8),
    (IndexSpec('ivfpq', {'nlist': 64, 'pq_m': 32, 'nbits': 6, 'nprobe': 16}), 0.7),
    (IndexSpec('ivfpq', {'nlist': 64, 'pq_m': 32, 'nbits': 6, 'nprobe': 16, 'rerank': 4}), 0.9),
], ids=['hnsw', 'hnsw-pca', 'ivfpq', 'ivfpq-rerank'])
def test_approximate_recall_against_exact_on_route(spec: IndexSpec, minimum_recall: float) -> None:
    """Recall@10 of an approximate index against exact on places with noisy revisits."""
    route = synthetic_route(6000, 128, 200, seed=21)
    exact = _database(route.map_descriptors, np.arange(6000))
    approximate = _database(route.map_descriptors, np.arange(6000), spec)
    truth = exact.search(route.query_descriptors, 10)
    found = approximate.search(route.query_descriptors, 10)
    recall = np.mean([len(set(t.ids) & set(f.ids)) / 10 for t, f in zip(truth, found, strict=True)])
    print(f'{spec.factory_string}: recall@10 {recall:.3f}')
    assert recall >= minimum_recall, f'{spec.factory_string}: recall@10 {recall:.3f}'
    top1 = np.mean([abs(f.ids[0] - p) <= 2 for f, p in zip(found, route.query_places, strict=True)])
    assert top1 >= 0.9
