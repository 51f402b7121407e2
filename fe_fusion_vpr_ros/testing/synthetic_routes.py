"""Synthetic descriptors with the structure of a driven route, for tests and benchmarks.

Uniform random vectors make every index look perfect or hopeless: their neighbours are
all equally far. Real place descriptors are not like that, and the differences matter
for approximate search:

- consecutive frames along a route are similar (a smooth walk in descriptor space, here
  a moving sum of ``window`` white-noise rows, so places ``window`` apart decorrelate);
- all descriptors share a common component (NetVLAD outputs sit in a cone);
- variance decays across dimensions (what PCA exploits), on shuffled coordinates;
- a revisit is its place plus appearance noise (another time of day).

So the exact top-10 of a revisit is its place and its route neighbours, with close
similarities: a demanding target for the recall of an approximate index.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ['SyntheticRoute', 'synthetic_route']

_CHUNK_VALUES = 1 << 24  # float64 values per smoothing chunk (128 MB)


@dataclass(frozen=True)
class SyntheticRoute:
    """A map traverse and noisy revisits of some of its places (all rows unit norm)."""

    map_descriptors: np.ndarray  # (n_places, dimension) float32
    query_descriptors: np.ndarray  # (n_queries, dimension) float32
    query_places: np.ndarray  # (n_queries,) int64: the map place each query revisits


def _normalize(rows: np.ndarray) -> np.ndarray:
    rows /= np.linalg.norm(rows, axis=1, keepdims=True)
    return rows


def synthetic_route(n_places: int, dimension: int, n_queries: int, *, seed: int = 0,
                    window: int = 10, common: float = 0.5, spectrum_decay: float = 1.0,
                    revisit_noise: float = 0.6) -> SyntheticRoute:
    """Generate a route of ``n_places`` descriptors and ``n_queries`` revisits, deterministically."""
    rng = np.random.default_rng(seed)
    scales = (1.0 + np.arange(dimension)) ** (-spectrum_decay / 2)
    scales = (scales / np.linalg.norm(scales) * np.sqrt(dimension))[rng.permutation(dimension)]
    scales = scales.astype(np.float32)
    common_direction = _normalize(rng.standard_normal((1, dimension)).astype(np.float32))[0]
    places = np.empty((n_places, dimension), dtype=np.float32)
    chunk = max(1, _CHUNK_VALUES // dimension)
    carry = rng.standard_normal((window, dimension), dtype=np.float32)
    for start in range(0, n_places, chunk):
        stop = min(n_places, start + chunk)
        block = np.concatenate([carry, rng.standard_normal((stop - start, dimension), dtype=np.float32)])
        sums = np.cumsum(block, axis=0, dtype=np.float64)
        moving = sums[window:] - sums[:-window]  # sum of the `window` rows ending at each row
        places[start:stop] = moving / np.sqrt(window) * scales
        carry = block[-window:]
    _normalize(places)
    places += common * common_direction
    _normalize(places)
    query_places = np.sort(rng.choice(n_places, size=n_queries, replace=n_queries > n_places))
    noise = rng.standard_normal((n_queries, dimension), dtype=np.float32) * scales / np.sqrt(dimension)
    queries = _normalize(places[query_places] + revisit_noise * noise)
    return SyntheticRoute(map_descriptors=places, query_descriptors=queries,
                          query_places=query_places.astype(np.int64))
