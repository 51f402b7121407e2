"""Descriptor checks done before FAISS sees an array.

FAISS asserts on a wrong dimension deep in C++ and silently computes garbage from NaNs or
integer arrays. Every descriptor batch the database takes (added, queried, training) is
checked here and comes out float32, C-contiguous, 2-D and L2-normalized, or is refused
with an error naming what was expected and what came.
"""

from __future__ import annotations

import numpy as np

from fe_fusion_vpr_ros.database.errors import DatabaseError, IncompatibleDatabaseError

__all__ = ['as_descriptors']


def as_descriptors(array: np.ndarray, dimension: int, what: str) -> np.ndarray:
    """Return ``array`` as normalized float32 rows of ``dimension``; (d,) becomes (1, d)."""
    if not isinstance(array, np.ndarray):
        msg = f'{what}: expected a numpy array of shape (n, {dimension}), got {type(array).__name__}'
        raise DatabaseError(msg)
    if not np.issubdtype(array.dtype, np.floating):
        msg = f'{what}: expected a floating-point dtype (float32), got {array.dtype}'
        raise DatabaseError(msg)
    rows = array[None] if array.ndim == 1 else array
    if rows.ndim != 2:
        msg = f'{what}: expected shape (n, {dimension}) or ({dimension},), got {array.shape}'
        raise DatabaseError(msg)
    if rows.shape[1] != dimension:
        msg = (f'{what}: expected descriptor dimension {dimension} (the database), got '
               f'{rows.shape[1]} (shape {array.shape}); descriptors from another model or PCA?')
        raise IncompatibleDatabaseError(msg)
    rows = np.ascontiguousarray(rows, dtype=np.float32)
    norms = np.linalg.norm(rows, axis=1)
    bad = np.flatnonzero(~np.isfinite(norms) | (norms == 0))
    if len(bad):
        msg = (f'{what}: {len(bad)} row(s) are zero or not finite (first: row {bad[0]}); '
               'expected finite, non-zero descriptors')
        raise DatabaseError(msg)
    return rows / norms[:, None]
