"""Photometric and event augmentation of training keyframes, as extra query traverses.

On a CPU only NetVLAD and DRW-Net train, on encoder maps cached once per sample, so an
augmentation drawn anew at every step would cost an encoder pass per step. Instead each
training keyframe gets ``copies`` perturbed versions when the sample cache is built: the
copies of traverse ``T`` form the traverse ``T+aug<k>``, each copy stored right after its
original (so ``T`` appears first and a database traverse stays the set's first), a query
traverse like any other: the triplet loss pulls a keyframe and its perturbed copies
together (its positive is its own place) and pushes them from other places. What is
perturbed is what a real camera changes between visits and between sensors, applied to
the raw keyframe before the model's normalization (so the perturbation reaches the
network as the normalization lets it):

- the intensity frame: gamma (``frame ** gamma``, log-uniform), gain (brightness
  scale), Gaussian blur (defocus, motion) and additive sensor noise, clipped to [0, 1];
- the event frame: binomial thinning of the ON/OFF counts (a less sensitive sensor, a
  higher contrast threshold, dropped packets), background noise events (Poisson per pixel)
  and hot pixels (a few pixels firing in every frame).

Every draw comes from one generator seeded by ``seed`` and the keyframe's stamp, so a
cache rebuilt from the same bags holds the same copies. Geometric augmentation (crops,
rotations) is not done.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from fe_fusion_vpr_ros.events import EventFrame
from fe_fusion_vpr_ros.pipeline import Keyframe
from fe_fusion_vpr_ros.training.errors import TrainingError

__all__ = ['Augmentation', 'augmented_name']


def augmented_name(traverse: str, copy: int) -> str:
    """The traverse name of the ``copy``-th (from 1) augmented copy of ``traverse``."""
    return f'{traverse}+aug{copy}'


@dataclass(frozen=True)
class Augmentation:
    """How many perturbed copies of each training keyframe to make, and the ranges drawn from."""

    copies: int = 0
    gamma: tuple[float, float] = (0.4, 2.5)
    gain: tuple[float, float] = (0.3, 1.3)
    blur_sigma_px: float = 1.5  # at most, uniform from 0, in sensor pixels
    noise_std: float = 0.02  # at most, uniform from 0, in units of full scale
    event_keep: tuple[float, float] = (0.3, 1.0)  # fraction of events kept
    noise_events_per_pixel: float = 0.02  # at most, Poisson mean per pixel and polarity
    hot_pixels: int = 20  # at most, each firing in both polarities
    seed: int = 0

    def __post_init__(self) -> None:
        ranges = {'gamma': self.gamma, 'gain': self.gain, 'event_keep': self.event_keep}
        for name, (low, high) in ranges.items():
            if not (math.isfinite(low) and math.isfinite(high) and 0 < low <= high):
                msg = f'augmentation: {name} must be a range 0 < low <= high, got {(low, high)}'
                raise TrainingError(msg)
        if self.event_keep[1] > 1:
            msg = f'augmentation: event_keep must lie within (0, 1], got {self.event_keep}'
            raise TrainingError(msg)
        for name in ('copies', 'blur_sigma_px', 'noise_std', 'noise_events_per_pixel', 'hot_pixels', 'seed'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                msg = f'augmentation: {name} must be >= 0, got {value!r}'
                raise TrainingError(msg)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (for the sample cache's key and the checkpoint's data)."""
        return dataclasses.asdict(self)

    def copies_of(self, keyframe: Keyframe) -> Iterator[Keyframe]:
        """The ``copies`` perturbed versions of ``keyframe`` (stamp, pose and size kept)."""
        rng = np.random.default_rng([self.seed, keyframe.stamp_ns])
        for _ in range(self.copies):
            yield dataclasses.replace(keyframe, gray=self._frame(keyframe.gray, rng),
                                      event_frame=self._events(keyframe.event_frame, rng))

    def _frame(self, gray: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        gamma = math.exp(rng.uniform(math.log(self.gamma[0]), math.log(self.gamma[1])))
        frame = (np.power(np.clip(gray, 0.0, 1.0), gamma) * rng.uniform(*self.gain)).astype(np.float32)
        sigma = rng.uniform(0.0, self.blur_sigma_px)
        if sigma > 0.1:
            frame = cv2.GaussianBlur(frame, (0, 0), sigma)
        frame = frame + rng.normal(0.0, rng.uniform(0.0, self.noise_std), frame.shape).astype(np.float32)
        return np.clip(frame, 0.0, 1.0).astype(np.float32)

    def _events(self, event_frame: EventFrame, rng: np.random.Generator) -> EventFrame:
        counts = rng.binomial(np.asarray(event_frame.counts, dtype=np.int64), rng.uniform(*self.event_keep))
        counts += rng.poisson(rng.uniform(0.0, self.noise_events_per_pixel), counts.shape)
        hot = int(rng.integers(0, self.hot_pixels + 1))
        if hot:
            _, height, width = counts.shape
            rows, cols = rng.integers(0, height, hot), rng.integers(0, width, hot)
            counts[:, rows, cols] += rng.integers(1, 6, (2, hot))
        counts = counts.astype(np.int32)
        total = int(counts.sum())
        return dataclasses.replace(event_frame, counts=counts, event_count=total, empty=total == 0)
