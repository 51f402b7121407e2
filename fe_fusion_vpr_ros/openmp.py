"""FAISS's OpenMP thread team, kept off small searches.

FAISS parallelizes a search over its queries, so a small batch gains nothing from a
thread team but still pays for starting one; on a loaded robot computer, where a team
member waits for a core, that costs tens of milliseconds (measured: 40 ms instead of
1.8 ms for one exact query over 10k x 512-d on 2 busy cores). :func:`calling_thread_only`
runs a block on the calling thread alone; ``omp_set_num_threads`` is per calling thread,
so other threads (the node's executor, a save) are unaffected.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import faiss

__all__ = ['calling_thread_only']


@contextlib.contextmanager
def calling_thread_only() -> Iterator[None]:
    """FAISS calls inside the block use one OpenMP thread (this thread's setting is put back after)."""
    previous = faiss.omp_get_max_threads()
    faiss.omp_set_num_threads(1)
    try:
        yield
    finally:
        faiss.omp_set_num_threads(previous)
