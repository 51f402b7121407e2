"""Consistency over time (pipeline/consistency.py): chains of adjacent verified places, by hand, without DDS."""

from __future__ import annotations

import pytest

from fe_fusion_vpr_ros.pipeline import PipelineError
from fe_fusion_vpr_ros.pipeline.consistency import ClosureEnd, ConsistencyTracker

_S = 1_000_000_000


def _end(stamp_s: float, x: float | None = None, traverse: str = 'map') -> ClosureEnd:
    return ClosureEnd(traverse, round(stamp_s * _S), None if x is None else (x, 0.0, 0.0))


def _query(tracker: ConsistencyTracker, stamp_s: float, x: float | None, *ends: ClosureEnd | None) -> list[bool]:
    return tracker.update(round(stamp_s * _S), None if x is None else (x, 0.0, 0.0), list(ends))


def test_one_frame_is_every_verified_candidate_and_two_need_the_keyframe_before() -> None:
    single = ConsistencyTracker(1)
    assert _query(single, 100, 0.0, _end(10, 0.0), None) == [True, False]
    pair = ConsistencyTracker(2)
    assert _query(pair, 100, 0.0, _end(10, 0.0)) == [False]  # nothing before it
    # 1 s and 10 m later: the next place of the map, 1 s and 10 m on, is confirmed; a place 40 s away,
    # one of another traverse, one 60 m away (stamps allow it, positions do not), or the same place
    # again (the query drove 10 m, the place did not move: a repeated facade) is not.
    assert _query(pair, 101, 10.0, _end(11, 10.0), _end(50, 10.0), _end(11, 10.0, 'other'), _end(11.5, 70.0),
                  _end(10.2, 0.5)) == [True, False, False, False, False]
    # A keyframe with nothing verified breaks every chain.
    assert _query(pair, 102, 20.0, None) == [False]
    assert _query(pair, 103, 30.0, _end(13, 30.0)) == [False]


def test_three_frames_need_a_chain_of_three_and_the_map_may_be_driven_backwards_but_not_turn_back() -> None:
    triple = ConsistencyTracker(3)
    assert _query(triple, 100, None, _end(50)) == [False]
    assert _query(triple, 101, None, _end(48)) == [False]
    assert _query(triple, 102, None, _end(46)) == [True]  # the map's drive the other way: coherent
    assert _query(triple, 103, None, _end(47.9)) == [False]  # turned back by more than the slack: a new chain
    # Twice the query's speed along the map is allowed, three times is not (beyond the 1 s slack).
    fast = ConsistencyTracker(2)
    _query(fast, 100, None, _end(10))
    assert _query(fast, 102, None, _end(14.5)) == [True]
    assert _query(fast, 104, None, _end(21.0)) == [False]
    # A stop (the query's stamps advance, the places' do not) keeps the chain.
    assert _query(fast, 105, None, _end(21.2)) == [True]


def test_settings_are_checked_and_reset_forgets() -> None:
    with pytest.raises(PipelineError, match='consistency_frames must be an integer >= 1'):
        ConsistencyTracker(0)
    tracker = ConsistencyTracker(2)
    _query(tracker, 100, None, _end(10))
    tracker.reset()
    assert _query(tracker, 101, None, _end(11)) == [False]
