"""The pixel baseline of robotics VPR: patch-normalised sum of absolute differences (SAD).

As in the Milford lab's SeqSLAM line of work, a frame becomes a 64 x 48 thumbnail (area
interpolation, so shrinking averages instead of aliasing), each 8 x 8 patch of which is
normalised to zero mean and unit deviation (local contrast, so a global brightness change
between day and dusk cancels); two places differ by the mean absolute difference of their
thumbnails. Every recognition figure of this project stands beside this yardstick, computed
on the very keyframes the network sees.

A thumbnail is 3072 float32 values (12 KiB): 120 MB for a 10,000-place map. The difference
matrix of Q queries against N places costs Q * N * 3072 absolute differences (FAISS's L1
kernel, both cores).
"""

from __future__ import annotations

import cv2
import faiss
import numpy as np

from fe_fusion_vpr_ros.errors import FeFusionVprError

__all__ = ['SAD_PATCH', 'SAD_SIZE', 'THUMBNAIL_DIM', 'sad_differences', 'sad_thumbnail', 'sad_thumbnails']

SAD_SIZE = (64, 48)  # (width, height) of the thumbnail, as in SeqSLAM
SAD_PATCH = 8  # side of the square patches normalised on their own
THUMBNAIL_DIM = SAD_SIZE[0] * SAD_SIZE[1]
# A patch flatter than this (grey levels on a 0-1 scale) has no contrast to normalise: it
# becomes zeros, so a blank sky or a black night patch matches other blank patches.
_FLAT_PATCH_STD = 1e-3


def sad_thumbnail(gray: np.ndarray) -> np.ndarray:
    """The (48, 64) float32 patch-normalised thumbnail of a grayscale frame (uint8, uint16 or float)."""
    frame = np.asarray(gray)
    if frame.ndim != 2 or min(frame.shape) < 1:
        msg = f'a SAD thumbnail needs a 2-D grayscale frame, got shape {frame.shape}'
        raise FeFusionVprError(msg)
    scale = {np.dtype(np.uint8): 1 / 255, np.dtype(np.uint16): 1 / 65535}.get(frame.dtype, 1.0)
    small = cv2.resize(frame.astype(np.float32) * np.float32(scale), SAD_SIZE, interpolation=cv2.INTER_AREA)
    height, width = SAD_SIZE[1], SAD_SIZE[0]
    patches = small.reshape(height // SAD_PATCH, SAD_PATCH, width // SAD_PATCH, SAD_PATCH)
    mean = patches.mean(axis=(1, 3), keepdims=True)
    std = patches.std(axis=(1, 3), keepdims=True)
    normalised = np.where(std > _FLAT_PATCH_STD, (patches - mean) / np.maximum(std, _FLAT_PATCH_STD), 0.0)
    return normalised.reshape(height, width).astype(np.float32)


def sad_thumbnails(frames: list[np.ndarray] | tuple[np.ndarray, ...]) -> np.ndarray:
    """(N, 3072) float32 thumbnails of ``frames``, row for row."""
    if not len(frames):
        return np.zeros((0, THUMBNAIL_DIM), dtype=np.float32)
    return np.stack([sad_thumbnail(frame).reshape(-1) for frame in frames])


def _thumbnail_rows(thumbnails: np.ndarray, name: str) -> np.ndarray:
    rows = np.ascontiguousarray(np.asarray(thumbnails, dtype=np.float32).reshape(len(thumbnails), -1))
    if rows.shape[1] != THUMBNAIL_DIM or not np.isfinite(rows).all():
        msg = (f'{name} must be finite SAD thumbnails of {SAD_SIZE[0]}x{SAD_SIZE[1]} = {THUMBNAIL_DIM} values each, '
               f'got shape {np.asarray(thumbnails).shape}')
        raise FeFusionVprError(msg)
    return rows


def sad_differences(query_thumbnails: np.ndarray, map_thumbnails: np.ndarray) -> np.ndarray:
    """(Q, N) float32 mean absolute differences between query and map thumbnails (lower = more alike)."""
    queries = _thumbnail_rows(query_thumbnails, 'query thumbnails')
    places = _thumbnail_rows(map_thumbnails, 'map thumbnails')
    if not len(queries) or not len(places):
        return np.zeros((len(queries), len(places)), dtype=np.float32)
    return faiss.pairwise_distances(queries, places, metric=faiss.METRIC_L1) / np.float32(THUMBNAIL_DIM)
