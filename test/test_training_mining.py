"""Weak supervision: positives within 25 m, negatives beyond 75 m, hard negatives; the loss."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fe_fusion_vpr_ros.training import TrainingError, TripletMiner, triplet_ranking_loss

torch.set_num_threads(1)


def _route(count: int, spacing: float, seed: int) -> np.ndarray:
    """Positions along a wiggly 3-D line, ``spacing`` metres apart on average."""
    rng = np.random.default_rng(seed)
    steps = rng.uniform(0.5, 1.5, (count, 1)) * spacing * np.array([[1.0, 0.0, 0.0]])
    steps[:, 1] = rng.normal(0, spacing / 3, count)
    steps[:, 2] = rng.normal(0, 0.2, count)
    return np.cumsum(steps, axis=0)


def _unit(rows: int, dim: int, rng: np.random.Generator) -> np.ndarray:
    values = rng.standard_normal((rows, dim)).astype(np.float32)
    return values / np.linalg.norm(values, axis=1, keepdims=True)


@pytest.fixture(scope='module')
def scene() -> dict[str, np.ndarray]:
    database = _route(300, 5.0, seed=1)
    queries = database[::3] + np.random.default_rng(2).normal(0, 4.0, (100, 3))
    rng = np.random.default_rng(3)
    return {'database': database, 'queries': queries, 'db_desc': _unit(300, 16, rng), 'q_desc': _unit(100, 16, rng)}


def test_positives_lie_within_25_m_and_negatives_beyond_75_m_by_brute_force(scene: dict[str, np.ndarray]) -> None:
    miner = TripletMiner(scene['database'], scene['queries'], candidates=1000, negatives=10, margin=0.1)
    distances = np.linalg.norm(scene['queries'][:, None] - scene['database'][None], axis=2)  # (Q, DB) metres
    for query, near in enumerate(miner.potential_positives):
        np.testing.assert_array_equal(near, np.flatnonzero(distances[query] <= 25.0))
        np.testing.assert_array_equal(miner.non_negatives[query], np.flatnonzero(distances[query] <= 75.0))
    mined = miner.mine(np.arange(100), scene['q_desc'], scene['db_desc'], np.random.default_rng(0))
    assert len(mined.triplets) + mined.skipped == 100 and len(mined.triplets) > 50
    squared = ((scene['q_desc'][:, None] - scene['db_desc'][None]) ** 2).sum(axis=2)  # (Q, DB) descriptor d^2
    for triplet in mined.triplets:
        metres = distances[triplet.query]
        assert metres[triplet.positive] <= 25.0
        near = np.flatnonzero(metres <= 25.0)
        assert triplet.positive == near[np.argmin(squared[triplet.query, near])], 'not the best-matching positive'
        negatives = np.asarray(triplet.negatives)
        assert 1 <= negatives.size <= 10 and len(set(negatives.tolist())) == negatives.size
        assert (metres[negatives] > 75.0).all()
        d_positive = squared[triplet.query, triplet.positive]
        assert (squared[triplet.query, negatives] < d_positive + 0.1 + 1e-5).all(), 'a negative satisfies the margin'
        assert (np.diff(squared[triplet.query, negatives]) >= -1e-6).all(), 'negatives are not hardest first'


def test_with_every_negative_as_candidate_the_hardest_violators_are_chosen(scene: dict[str, np.ndarray]) -> None:
    miner = TripletMiner(scene['database'], scene['queries'], candidates=300, negatives=10)
    mined = miner.mine(np.arange(100), scene['q_desc'], scene['db_desc'], np.random.default_rng(0))
    distances = np.linalg.norm(scene['queries'][:, None] - scene['database'][None], axis=2)
    squared = ((scene['q_desc'][:, None] - scene['db_desc'][None]) ** 2).sum(axis=2)
    for triplet in mined.triplets:
        far = np.flatnonzero(distances[triplet.query] > 75.0)
        violating = far[squared[triplet.query, far] < squared[triplet.query, triplet.positive] + 0.1]
        expected = violating[np.argsort(squared[triplet.query, violating], kind='stable')[:10]]
        assert triplet.negatives == tuple(expected.tolist())


def test_mining_is_deterministic_given_the_generator(scene: dict[str, np.ndarray]) -> None:
    miner = TripletMiner(scene['database'], scene['queries'], candidates=50, negatives=5)
    args = (np.arange(0, 100, 2), scene['q_desc'][::2], scene['db_desc'])
    first = miner.mine(*args, np.random.default_rng(7))
    assert miner.mine(*args, np.random.default_rng(7)) == first
    assert miner.mine(*args, np.random.default_rng(8)) != first
    # The number of draws does not depend on the descriptors: the generator ends in the same state.
    ones, twos = np.random.default_rng(7), np.random.default_rng(7)
    miner.mine(*args, ones)
    miner.mine(args[0], -args[1], args[2], twos)
    assert ones.bit_generator.state == twos.bit_generator.state


def test_candidates_are_uniform_over_the_negatives_only() -> None:
    database = np.stack([np.arange(0.0, 1000.0, 10.0), np.zeros(100), np.zeros(100)], axis=1)
    miner = TripletMiner(database, database[50:51], candidates=10, negatives=10, margin=10.0)
    rng = np.random.default_rng(0)
    counts = np.zeros(100)
    for _ in range(400):
        mined = miner.mine(np.zeros(1, np.int64), np.ones((1, 4), np.float32) / 2,
                           np.ones((100, 4), np.float32) / 2, rng)
        counts[list(mined.triplets[0].negatives)] += 1
    assert counts[43:58].sum() == 0, 'a sample within 75 m was drawn as a negative'
    allowed = counts[np.r_[0:43, 58:100]]
    assert allowed.min() > 0 and allowed.max() < 3 * allowed.mean()


def test_bad_positions_are_refused_with_the_reason(scene: dict[str, np.ndarray]) -> None:
    database, queries = scene['database'], scene['queries']
    with pytest.raises(TrainingError, match='no database positions'):
        TripletMiner(np.zeros((0, 3)), queries)
    unknown = queries.copy()
    unknown[4] = np.nan
    with pytest.raises(TrainingError, match=r'1 of 100 query samples have no position \(first: sample 4\)'):
        TripletMiner(database, unknown)
    with pytest.raises(TrainingError, match=r'none of the 100 queries has a database sample within 25.0 m'):
        TripletMiner(database, queries + 5000.0)
    short = database[:10]  # about 50 m of travel
    with pytest.raises(TrainingError, match=r'no database sample lies beyond the negative distance 75.0 m.*spans only'):
        TripletMiner(short, short[:3])
    with pytest.raises(TrainingError, match='positive radius <= negative radius'):
        TripletMiner(database, queries, positive_radius=80.0)


def test_the_loss_is_the_mean_hinge_on_squared_distances() -> None:
    rng = np.random.default_rng(0)
    q, p = (torch.from_numpy(_unit(3, 8, rng)) for _ in range(2))
    n = torch.from_numpy(_unit(5, 8, rng))
    owners = torch.tensor([0, 0, 1, 2, 2])
    expected = np.mean([max(0.0, 0.1 + float(((q[o] - p[o]) ** 2).sum()) - float(((q[o] - n[t]) ** 2).sum()))
                        for t, o in enumerate(owners.tolist())])
    assert float(triplet_ranking_loss(q, p, n, owners, 0.1)) == pytest.approx(expected, rel=1e-6)
    # Negatives beyond the margin cost nothing.
    far = torch.nn.functional.normalize(q[owners] + 3.0, dim=1)
    assert float(triplet_ranking_loss(q, q, far, owners, 0.1)) == 0.0
    with pytest.raises(TrainingError, match='owners'):
        triplet_ranking_loss(q, p, n, owners[:2])
    with pytest.raises(TrainingError, match='no negatives'):
        triplet_ranking_loss(q, p, n[:0], owners[:0])


def test_a_query_without_a_potential_positive_is_skipped_and_counted(scene: dict[str, np.ndarray]) -> None:
    # Query 7 drove a detour (or its GPS is offset) 5 km away: never a triplet, never fatal.
    astray = scene['queries'].copy()
    astray[7] += 5000.0
    miner = TripletMiner(scene['database'], astray, candidates=100, negatives=10, margin=0.1)
    np.testing.assert_array_equal(miner.without_positive, [7])
    np.testing.assert_array_equal(miner.trainable_queries, np.delete(np.arange(100), 7))
    mined = miner.mine(np.arange(100), scene['q_desc'], scene['db_desc'], np.random.default_rng(0))
    assert mined.without_positive == 1 and 7 not in {t.query for t in mined.triplets}
    # The other queries' triplets are those of a miner that never saw query 7 (same draws).
    reference = TripletMiner(scene['database'], scene['queries'], candidates=100, negatives=10, margin=0.1)
    kept = reference.mine(np.arange(100), scene['q_desc'], scene['db_desc'], np.random.default_rng(0))
    assert mined.triplets == tuple(t for t in kept.triplets if t.query != 7)
