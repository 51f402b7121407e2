"""An append-only int64 array of place stamps, kept in memory for exclusion masks.

Exclusion runs on every query, so stamps must not come from SQLite each time. Appends
grow capacity geometrically (amortized O(1) per place, the node adds one per frame), and
the log tracks whether stamps are non-decreasing in id order, which lets exclusion use
binary search instead of a mask.
"""

from __future__ import annotations

import numpy as np

__all__ = ['StampLog']


class StampLog:
    """Stamps in id order; the caller synchronizes (the database's lock)."""

    def __init__(self, stamps_ns: np.ndarray | None = None) -> None:
        initial = np.zeros(0, np.int64) if stamps_ns is None else np.asarray(stamps_ns, np.int64)
        self._buffer = np.empty(max(1024, 2 * len(initial)), dtype=np.int64)
        self._buffer[:len(initial)] = initial
        self._count = len(initial)
        self._sorted = bool(np.all(initial[1:] >= initial[:-1]))

    def __len__(self) -> int:
        return self._count

    @property
    def is_sorted(self) -> bool:
        """Whether stamps are non-decreasing with id."""
        return self._sorted

    def view(self) -> np.ndarray:
        """The stamps (a view: valid until the next ``extend``)."""
        return self._buffer[:self._count]

    def extend(self, stamps_ns: np.ndarray) -> None:
        """Append stamps of newly added places."""
        stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
        if not len(stamps_ns):
            return
        needed = self._count + len(stamps_ns)
        if needed > len(self._buffer):
            grown = np.empty(max(needed, 2 * len(self._buffer)), dtype=np.int64)
            grown[:self._count] = self.view()
            self._buffer = grown
        if self._sorted:
            previous = self._buffer[self._count - 1] if self._count else stamps_ns[0]
            self._sorted = bool(stamps_ns[0] >= previous and np.all(stamps_ns[1:] >= stamps_ns[:-1]))
        self._buffer[self._count:needed] = stamps_ns
        self._count = needed
