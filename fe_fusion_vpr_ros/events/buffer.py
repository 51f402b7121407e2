"""A time-ordered, size-bounded event buffer for cutting windows by time.

Packets are appended as chunks without copying; the chunks are merged (and sorted, only
when packets arrived out of order) lazily when a window is cut, so a steady stream costs
one concatenation per frame. Memory is bounded by a maximum event count: beyond it the
oldest events are dropped and counted, and the time of the newest dropped event is kept
so a frame whose window reaches into dropped time can say so.
"""

from __future__ import annotations

import numpy as np

from msg_adapters.events.dtype import concatenate_events, empty_events

__all__ = ['EventBuffer']


class EventBuffer:
    """Events in time order, at most ``max_events`` of them."""

    def __init__(self, max_events: int) -> None:
        self.max_events = max_events
        self.dropped = 0
        self.dropped_until_ns: int | None = None  # newest time among dropped events
        self._chunks: list[np.ndarray] = []
        self._size = 0
        self._ordered = True  # chunks concatenate to a time-sorted array
        self.newest_ns: int | None = None

    def __len__(self) -> int:
        return self._size

    def clear(self) -> None:
        """Drop everything (after a clock jump); counters are kept."""
        self._chunks.clear()
        self._size = 0
        self._ordered = True
        self.newest_ns = None
        self.dropped_until_ns = None

    def add(self, events: np.ndarray, *, sorted_times: bool | None = None) -> None:
        """Append events (any order); the oldest go when the buffer is full.

        ``sorted_times`` says whether the chunk is time-sorted when the caller knows.
        """
        if events.size == 0:
            return
        times = events['t']
        if sorted_times is None:
            sorted_times = not np.any(times[1:] < times[:-1])
        in_order = self.newest_ns is None or int(times[0]) >= self.newest_ns
        self._ordered = self._ordered and in_order and sorted_times
        self._chunks.append(events)
        self._size += events.size
        newest = int(times[-1]) if sorted_times else int(times.max())
        self.newest_ns = newest if self.newest_ns is None else max(self.newest_ns, newest)
        if self._size > self.max_events:
            merged = self._merged()
            excess = merged.size - self.max_events
            self._drop(merged[:excess])
            self._chunks = [merged[excess:]]
            self._size = self.max_events

    def window(self, start_ns: int, end_ns: int) -> np.ndarray:
        """Events with ``start_ns < t <= end_ns`` (a view; do not keep it across adds)."""
        merged = self._merged()
        times = merged['t']
        low, high = np.searchsorted(times, [start_ns, end_ns], side='right')
        return merged[low:high]

    def discard_until(self, time_ns: int) -> None:
        """Forget events with ``t <= time_ns``: no future window needs them."""
        if self._size == 0:
            return
        if self._ordered:  # whole chunks first, then a cut in the first one: no merge needed
            while self._chunks and int(self._chunks[0]['t'][-1]) <= time_ns:
                self._size -= self._chunks.pop(0).size
            if self._chunks and int(self._chunks[0]['t'][0]) <= time_ns:
                first = self._chunks[0]
                cut = int(np.searchsorted(first['t'], time_ns, side='right'))
                self._chunks[0] = first[cut:]
                self._size -= cut
            return
        merged = self._merged()
        cut = int(np.searchsorted(merged['t'], time_ns, side='right'))
        self._chunks = [merged[cut:]] if cut < merged.size else []
        self._size = merged.size - cut

    def _drop(self, events: np.ndarray) -> None:
        self.dropped += events.size
        newest = int(events['t'][-1])
        self.dropped_until_ns = newest if self.dropped_until_ns is None else max(self.dropped_until_ns, newest)

    def _merged(self) -> np.ndarray:
        if not self._chunks:
            return empty_events()
        if len(self._chunks) > 1:
            merged = concatenate_events(self._chunks)
            self._chunks = [merged]
        merged = self._chunks[0]
        if not self._ordered:
            merged = merged.take(np.argsort(merged['t'], kind='stable'))
            self._chunks = [merged]
            self._ordered = True
        return merged
