"""A readers-writer lock for one writer and many concurrent readers.

FAISS indexes may be searched from several threads at once, but an ``add`` must not run
while any search does (the vectors and, for HNSW, the graph are being reallocated and
relinked). The FAISS Python bindings release the GIL during search, so readers really run
in parallel. A plain mutex would serialize queries; this lock lets readers share and
gives a waiting writer priority, so a stream of queries cannot starve the node's adds.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator

__all__ = ['ReadWriteLock']


class ReadWriteLock:
    """Shared (read) / exclusive (write) lock; writers are preferred. Not reentrant."""

    def __init__(self) -> None:
        self._condition = threading.Condition(threading.Lock())
        self._readers = 0
        self._writer_active = False
        self._writers_waiting = 0

    @contextlib.contextmanager
    def read(self) -> Iterator[None]:
        """Hold the lock shared for the block."""
        with self._condition:
            while self._writer_active or self._writers_waiting:
                self._condition.wait()
            self._readers += 1
        try:
            yield
        finally:
            with self._condition:
                self._readers -= 1
                if not self._readers:
                    self._condition.notify_all()

    @contextlib.contextmanager
    def write(self) -> Iterator[None]:
        """Hold the lock exclusively for the block."""
        with self._condition:
            self._writers_waiting += 1
            while self._writer_active or self._readers:
                self._condition.wait()
            self._writers_waiting -= 1
            self._writer_active = True
        try:
            yield
        finally:
            with self._condition:
                self._writer_active = False
                self._condition.notify_all()
