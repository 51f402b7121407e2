"""Synthetic traverses for the training tests: a textured corridor driven along a line.

One long random texture (smoothed noise plus rectangles, repeatable per seed) is the world;
a sample at position x (metres along the line, 2 px per metre) sees the 64-pixel-wide
window starting at column 2x, so samples 25 m apart still overlap and samples 75 m apart
share nothing. A traverse is a pass along the line: the database pass is clean, query passes
see the same windows shifted by a few metres, with a gain change and frame noise. Every
pass, the database one included, has occluders ("traffic"): patches of one striped pattern
at random places that differ per pass, which make unrelated places look alike until the
network learns to discount that pattern. Event frames are the ON/OFF log-intensity
crossings of a small sideways motion, as in :mod:`~fe_fusion_vpr_ros.testing.textured_inputs`.
"""

from __future__ import annotations

import numpy as np

from fe_fusion_vpr_ros.network import Normalization
from fe_fusion_vpr_ros.training import Samples

__all__ = ['PIXELS_PER_METRE', 'RADII', 'SIZE', 'TINY', 'as_samples', 'corridor', 'corridor_sets', 'traverse_samples']

SIZE = 64
PIXELS_PER_METRE = 2
_THRESHOLD = 0.15
#: The tiny network the training tests train (models/*.yaml keys).
TINY = {'name': 'tiny', 'input': {'height': SIZE, 'width': SIZE}, 'fusion_channels': 32, 'netvlad_clusters': 8}
# Places every 10 m; a window sees 32 m of the corridor, so with positive = negative radius =
# recall radius = 20 m the loss and the recall judge the same neighbourhood.
RADII = {'positive_radius_m': 20.0, 'negative_radius_m': 20.0, 'recall_radius_m': 20.0}


def corridor(length_m: float, seed: int = 0) -> np.ndarray:
    """The world texture in [0, 1], (SIZE, width) for ``length_m`` metres of travel."""
    rng = np.random.default_rng(seed)
    width = int(length_m * PIXELS_PER_METRE) + SIZE + 16
    noise = rng.standard_normal((SIZE, width))
    spectrum = np.fft.rfft2(noise)
    fy = np.fft.fftfreq(SIZE)[:, None]
    fx = np.fft.rfftfreq(width)[None, :]
    texture = np.fft.irfft2(spectrum * np.exp(-(fx ** 2 + fy ** 2) / (2 * 0.06 ** 2)), s=(SIZE, width))
    for _ in range(width // 12):
        top, left = rng.integers(0, SIZE - 6), rng.integers(0, width - 6)
        texture[top:top + rng.integers(4, SIZE // 2), left:left + rng.integers(3, 14)] += rng.uniform(-1.5, 1.5)
    texture -= texture.min()
    return texture / texture.max()


def traverse_samples(world: np.ndarray, positions_m: np.ndarray, name: str, *, seed: int | None = None,
                     noise: float = 0.0, occluders: int = 0, gain: float = 1.0,
                     ) -> list[tuple[np.ndarray, np.ndarray, int, np.ndarray, str]]:
    """Samples (frame, events, stamp_ns, xyz, traverse) of one pass; ``seed`` draws its nuisances."""
    rng = np.random.default_rng(seed)
    norm = Normalization()
    samples = []
    for i, x in enumerate(positions_m):
        left = int(np.rint(x * PIXELS_PER_METRE))
        views = [world[:, left + shift:left + shift + SIZE].copy() for shift in (0, 3)]
        for _ in range(occluders):
            top, col = rng.integers(0, SIZE - 16), rng.integers(0, SIZE - 16)
            height, width = rng.integers(16, 40), rng.integers(16, 40)
            stripes = (np.arange(SIZE)[None, :] // 2 % 2).astype(float) * np.ones((SIZE, 1))
            for view in views:
                patch = view[top:top + height, col:col + width]
                patch[:] = stripes[:patch.shape[0], :patch.shape[1]]
        before, after = (np.clip(v * gain, 0, 1) for v in views)
        # Events come from the scene's motion; sensor noise only touches the frame.
        change = np.log(after + 0.05) - np.log(before + 0.05)
        counts = np.stack([np.floor(np.maximum(change, 0) / _THRESHOLD), np.floor(np.maximum(-change, 0) / _THRESHOLD)])
        frame = np.clip(after + rng.normal(0, noise, after.shape), 0, 1)
        samples.append((norm.apply_frame(frame)[None], norm.apply_events(counts), 10**9 * i,
                        np.array([x, 0.0, 0.0]), name))
    return samples


def as_samples(*passes: list[tuple[np.ndarray, np.ndarray, int, np.ndarray, str]]) -> Samples:
    """In-memory :class:`Samples` of the given passes, in order."""
    rows = [row for rows in passes for row in rows]
    return Samples.from_arrays(np.stack([r[0] for r in rows]), np.stack([r[1] for r in rows]),
                               [r[2] for r in rows], np.stack([r[3] for r in rows]), [r[4] for r in rows])


def corridor_sets(length_m: float, query_passes: int, world_seed: int = 2) -> tuple[Samples, Samples]:
    """Training set (database pass + ``query_passes``) and validation set (database + a held-out pass)."""
    world = corridor(length_m, seed=world_seed)
    places = np.arange(0.0, length_m, 10.0)
    nuisance = {'noise': 0.05, 'gain': 0.8}
    database = traverse_samples(world, places, 'reference', seed=100)
    queries = [traverse_samples(world, places + 3 + i % 3, f'pass{i}', seed=i, **nuisance) for i in range(query_passes)]
    held_out = traverse_samples(world, places + 4, 'held_out', seed=99, **nuisance)
    return as_samples(database, *queries), as_samples(database, held_out)
