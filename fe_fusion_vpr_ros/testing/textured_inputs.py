"""Textured test inputs for the network tests: procedural scenes and the events of a small motion.

Not random noise: each "place" (seed) is a repeatable mix of oriented gratings and
rectangles (facade-like structure), and its event frame is the ON/OFF count of log-intensity
threshold crossings between two views shifted by a few pixels, as an event camera moving
sideways would see. Both are normalized with the model's :class:`Normalization`.
"""

from __future__ import annotations

import numpy as np
import torch

from fe_fusion_vpr_ros.network import Normalization

__all__ = ['textured_batch', 'textured_scene']

_CONTRAST_THRESHOLD = 0.15  # log-intensity step per event


def textured_scene(seed: int, height: int, width: int) -> np.ndarray:
    """A grayscale scene in [0, 1] (height, width + 8), repeatable per seed."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width + 8].astype(np.float32) / max(height, width)
    scene = np.zeros_like(xx)
    for _ in range(5):
        angle, frequency, phase = rng.uniform(0, np.pi), rng.uniform(3, 25), rng.uniform(0, 2 * np.pi)
        scene += rng.uniform(0.2, 1.0) * np.sin(2 * np.pi * frequency * (xx * np.cos(angle) + yy * np.sin(angle))
                                                + phase)
    for _ in range(6):
        top, left = rng.integers(0, height - 4), rng.integers(0, width)
        scene[top:top + rng.integers(4, height // 2), left:left + rng.integers(4, width // 2)] += rng.uniform(-2, 2)
    scene -= scene.min()
    return scene / scene.max()


def textured_batch(seeds: list[int], height: int, width: int, normalization: Normalization | None = None,
                   shift: int = 3) -> tuple[torch.Tensor, torch.Tensor]:
    """Normalized frames (B, 1, H, W) and event frames (B, 2, H, W) for the given places."""
    norm = normalization or Normalization()
    frames, events = [], []
    for seed in seeds:
        scene = textured_scene(seed, height, width)
        before, after = scene[:, :width], scene[:, shift:shift + width]
        log_change = np.log(after + 0.05) - np.log(before + 0.05)
        counts = np.stack([np.floor(np.maximum(log_change, 0) / _CONTRAST_THRESHOLD),
                           np.floor(np.maximum(-log_change, 0) / _CONTRAST_THRESHOLD)])
        frames.append(norm.apply_frame(after)[None])
        events.append(norm.apply_events(counts))
    return torch.from_numpy(np.stack(frames)), torch.from_numpy(np.stack(events))
