"""Temporal exclusion: which places a query may match, as a FAISS ID selector.

A loop-closure query must not match the frames just before it (they look the same
because they are the same place, seconds ago). The excluded places are removed inside
the FAISS search through an ``IDSelector``, before the top-k is taken, so however many
recent frames there are, the k results are all eligible places.

Place ids are FAISS row numbers assigned in insertion order. While stamps are also in
that order (a node or a bag adds frames in time order) the excluded stamps form id
intervals found by binary search, and the selector is one or two ``IDSelectorRange``:
O(log n) per query. Otherwise (e.g. after appending an older traverse) a bitmap of
eligible ids is built with numpy: O(n / 8) bytes per query.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import faiss
import numpy as np

from fe_fusion_vpr_ros.database.errors import DatabaseError

__all__ = ['TemporalExclusion', 'eligible_selector', 'eligible_mask']


@dataclass(frozen=True)
class TemporalExclusion:
    """Places a search must not return.

    ``newer_than_ns``: exclude places stamped strictly after this absolute stamp.
    ``window_ns``: exclude places within this many nanoseconds of the query's own stamp
    (inclusive), before or after it; needs the query stamps.
    """

    newer_than_ns: int | None = None
    window_ns: int | None = None

    def __post_init__(self) -> None:
        if self.window_ns is not None and self.window_ns < 0:
            msg = f'TemporalExclusion.window_ns: expected >= 0 nanoseconds, got {self.window_ns}'
            raise DatabaseError(msg)

    @property
    def needs_query_stamp(self) -> bool:
        """Whether the excluded set depends on each query's stamp."""
        return self.window_ns is not None


def eligible_mask(stamps_ns: np.ndarray, exclusion: TemporalExclusion,
                  query_stamp_ns: int | None) -> np.ndarray:
    """Boolean mask of places a query may return (the reference the selectors implement)."""
    eligible = np.ones(stamps_ns.shape, dtype=bool)
    if exclusion.newer_than_ns is not None:
        eligible &= stamps_ns <= exclusion.newer_than_ns
    if exclusion.window_ns is not None:
        eligible &= (stamps_ns < query_stamp_ns - exclusion.window_ns) | (
            stamps_ns > query_stamp_ns + exclusion.window_ns)
    return eligible


def _eligible_intervals(stamps_ns: np.ndarray, exclusion: TemporalExclusion,
                        query_stamp_ns: int | None) -> list[tuple[int, int]]:
    """Eligible id intervals [start, stop) for stamps sorted in id order."""
    count = len(stamps_ns)
    excluded: list[tuple[int, int]] = []
    if exclusion.newer_than_ns is not None:
        excluded.append((int(np.searchsorted(stamps_ns, exclusion.newer_than_ns, 'right')), count))
    if exclusion.window_ns is not None:
        start = np.searchsorted(stamps_ns, query_stamp_ns - exclusion.window_ns, 'left')
        stop = np.searchsorted(stamps_ns, query_stamp_ns + exclusion.window_ns, 'right')
        excluded.append((int(start), int(stop)))
    eligible, cursor = [], 0
    for start, stop in sorted(excluded):
        if start > cursor:
            eligible.append((cursor, start))
        cursor = max(cursor, stop)
    if cursor < count:
        eligible.append((cursor, count))
    return eligible


def eligible_selector(stamps_ns: np.ndarray, stamps_sorted: bool, exclusion: TemporalExclusion,
                      query_stamp_ns: int | None) -> Any | None:
    """A FAISS selector of the eligible places, or None when no place is eligible."""
    if not stamps_sorted:
        mask = eligible_mask(stamps_ns, exclusion, query_stamp_ns)
        if not mask.any():
            return None
        return faiss.IDSelectorBitmap(np.packbits(mask, bitorder='little'))
    ranges = [faiss.IDSelectorRange(start, stop)
              for start, stop in _eligible_intervals(stamps_ns, exclusion, query_stamp_ns)]
    if not ranges:
        return None
    selector = ranges[0]
    for other in ranges[1:]:
        selector = faiss.IDSelectorOr(selector, other)
    return selector
