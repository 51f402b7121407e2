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
  and hot pixels (a few pixels firing in every frame);
- both, alike: a small rotation about the image centre (a camera mounted with some roll, a
  car leaning in a turn) and a small shift (a crop offset: another mounting, a lateral
  offset in the lane), one affine warp for the frame and the event frame so the two stay
  registered; the frame's border is reflected, the event frame's is empty (no events were
  seen there).

Every draw comes from one generator seeded by ``seed`` and the keyframe's stamp, so a
cache rebuilt from the same bags holds the same copies.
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
    rotation_deg: float = 3.0  # at most, uniform in +-, about the image centre
    shift_fraction: float = 0.03  # at most, uniform in +-, of the width (x) and the height (y)
    seed: int = 0

    def __post_init__(self) -> None:
        ranges = {'gamma': self.gamma, 'gain': self.gain, 'event_keep': self.event_keep}
        for name, (low, high) in ranges.items():
            if not (math.isfinite(low) and math.isfinite(high) and 0 < low <= high):
                msg = f'augmentation: {name} must be a range 0 < low <= high, got {(low, high)}'
                raise TrainingError(msg)
        if self.shift_fraction >= 0.5 or self.rotation_deg > 45:
            msg = (f'augmentation: shift_fraction must be < 0.5 and rotation_deg <= 45 (a small change of '
                   f'mounting), got {self.shift_fraction} and {self.rotation_deg}')
            raise TrainingError(msg)
        if self.event_keep[1] > 1:
            msg = f'augmentation: event_keep must lie within (0, 1], got {self.event_keep}'
            raise TrainingError(msg)
        for name in ('copies', 'blur_sigma_px', 'noise_std', 'noise_events_per_pixel', 'hot_pixels',
                     'rotation_deg', 'shift_fraction', 'seed'):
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
            gray, event_frame = self._frame(keyframe.gray, rng), self._events(keyframe.event_frame, rng)
            angle = rng.uniform(-self.rotation_deg, self.rotation_deg)
            shift = rng.uniform(-self.shift_fraction, self.shift_fraction, 2)
            # OpenCV warps no int32 planes; counts below 2^24 are exact in float32.
            counts = _warped(event_frame.counts.astype(np.float32), angle, shift, cv2.INTER_NEAREST,
                             cv2.BORDER_CONSTANT).astype(np.int32)
            total = int(counts.sum())
            yield dataclasses.replace(
                keyframe, gray=_warped(gray, angle, shift, cv2.INTER_LINEAR, cv2.BORDER_REFLECT),
                event_frame=dataclasses.replace(event_frame, counts=counts, event_count=total, empty=total == 0))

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


def _warped(image: np.ndarray, angle_deg: float, shift: np.ndarray, interpolation: int, border: int) -> np.ndarray:
    """``image`` (H, W) or (C, H, W) rotated by ``angle_deg`` about its centre and shifted by ``shift`` x (W, H).

    The same (angle, shift) gives the same geometric change at any image size, so a frame and
    an event frame of different resolutions stay registered. Nearest-neighbour keeps event
    counts whole.
    """
    if angle_deg == 0.0 and not shift.any():
        return image
    height, width = image.shape[-2:]
    matrix = cv2.getRotationMatrix2D(((width - 1) / 2.0, (height - 1) / 2.0), angle_deg, 1.0)
    matrix[:, 2] += shift * (width, height)
    planes = image.reshape(-1, height, width)
    warped = [cv2.warpAffine(plane, matrix, (width, height), flags=interpolation, borderMode=border)
              for plane in planes]
    return np.stack(warped).reshape(image.shape).astype(image.dtype)
