"""Consistency over time: a verified closure counts when the keyframes before it matched places beside it.

One wrong loop closure can wreck a pose graph, and wrong places do reach the inlier
threshold now and then (repeated facades, road markings). A true revisit goes on: the
next query keyframe matches the next place of the same traverse. ORB-SLAM3 accepts a
loop only after consecutive consistent candidates; :class:`ConsistencyTracker` does the
same on the stream of query keyframes, causally (a row is published once, when its
keyframe is processed, so only earlier keyframes can vouch for it).

A verified candidate of query keyframe k is *adjacent* to a verified candidate of the
keyframe processed before it (k - 1) when both places are of one traverse of the map
(``Place.source_bag`` and ``Place.sequence``: a bag, or one node session) and the place
moved as the query did:

- in time: |place stamp difference| <= ``max_slope`` x the query stamp difference +
  ``slack_s`` (the map's drive may be up to ``max_slope`` times faster; the slack is
  a place spacing or two), and in the same direction as the chain so far (a traverse
  driven backwards is coherent too, a chain that turns back is not);
- in space, where both places and both queries have positions: the places are as far
  apart as the two queries, within ``radius_m`` (a place spacing plus position noise).
  Distances, not vectors, because the map's frame and the live odometry's may differ;
  and distances do not depend on the two drives' speeds, so a wrong place matched again
  and again while the query drives on (a repeated facade) breaks the chain here.

A candidate's chain is 1 + the longest chain of an adjacent candidate of keyframe k - 1;
it is *consistent* when its chain spans ``frames`` keyframes (``consistency_frames``;
1: every verified candidate is consistent). An unverified candidate has no chain.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Sequence
from dataclasses import dataclass

from fe_fusion_vpr_ros.pipeline.errors import PipelineError
from msg_adapters import NS_PER_S

__all__ = ['ClosureEnd', 'ConsistencyTracker']


@dataclass(frozen=True)
class ClosureEnd:
    """What consistency needs of one verified candidate: its place's traverse, stamp and position."""

    traverse: Hashable  # the place's (Place.source_bag, Place.sequence): one drive of the map
    stamp_ns: int
    position: tuple[float, float, float] | None


@dataclass(frozen=True)
class _Chain:
    end: ClosureEnd
    length: int
    direction: int  # sign of the place stamps' advance along the chain; 0 until it moved


class ConsistencyTracker:
    """Chains of adjacent verified candidates over consecutive query keyframes; see the module docstring."""

    def __init__(self, frames: int, *, max_slope: float = 2.0, slack_s: float = 1.0, radius_m: float = 5.0) -> None:
        if not isinstance(frames, int) or frames < 1:
            msg = f'consistency_frames must be an integer >= 1, got {frames!r}'
            raise PipelineError(msg)
        self.frames = frames
        self._max_slope, self._slack_ns, self._radius_m = max_slope, round(slack_s * NS_PER_S), radius_m
        self._previous: list[_Chain] = []
        self._query: tuple[int, tuple[float, float, float] | None] | None = None

    def update(self, query_stamp_ns: int, query_position: tuple[float, float, float] | None,
               ends: Sequence[ClosureEnd | None]) -> list[bool]:
        """One query keyframe's candidates (None: not verified), in order: which are consistent."""
        chains: list[_Chain | None] = []
        for end in ends:
            if end is None:
                chains.append(None)
                continue
            best = _Chain(end, 1, 0)
            for previous in self._previous if self._query is not None else ():
                step = self._step(previous, end, query_stamp_ns, query_position)
                if step is not None and previous.length + 1 > best.length:
                    best = _Chain(end, previous.length + 1, step or previous.direction)
            chains.append(best)
        self._previous = [c for c in chains if c is not None]
        self._query = (query_stamp_ns, query_position)
        return [c is not None and c.length >= self.frames for c in chains]

    def _step(self, previous: _Chain, end: ClosureEnd, query_stamp_ns: int,
              query_position: tuple[float, float, float] | None) -> int | None:
        """The direction (-1, 0, 1) of a coherent step from ``previous`` to ``end``; None when they are not adjacent."""
        if end.traverse != previous.end.traverse:
            return None
        last_stamp_ns, last_position = self._query
        query_dt = abs(query_stamp_ns - last_stamp_ns)
        advance = end.stamp_ns - previous.end.stamp_ns
        if abs(advance) > self._max_slope * query_dt + self._slack_ns:
            return None
        direction = 0 if abs(advance) <= self._slack_ns else (1 if advance > 0 else -1)
        if direction and previous.direction and direction != previous.direction:
            return None  # the chain turned back along the map
        if None not in (end.position, previous.end.position, query_position, last_position):
            travel = math.dist(query_position, last_position)
            if abs(math.dist(end.position, previous.end.position) - travel) > self._radius_m:
                return None
        return direction

    def reset(self) -> None:
        """Forget the chains (a restart: the next keyframe does not follow the last one)."""
        self._previous, self._query = [], None
