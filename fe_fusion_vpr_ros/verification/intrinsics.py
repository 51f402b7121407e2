"""Pinhole camera intrinsics for the essential-matrix check, from CameraInfo or a manifest.

:class:`CameraIntrinsics` holds the focal lengths and principal point in pixels of the
image the features were extracted from, that image's size, and optional lens distortion.
It is built from a ``sensor_msgs/CameraInfo``-like object (``k``, ``width``, ``height``,
optionally ``d``, ``distortion_model``, ``binning_x``/``binning_y``; ROS 1 spells them
``K``/``D``) or from the ``camera`` block of a simulated bag's manifest
(:mod:`fe_fusion_vpr_ros.sim.writer`; no distortion there).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from fe_fusion_vpr_ros.verification.errors import IntrinsicsError

__all__ = ['DISTORTION_MODELS', 'CameraIntrinsics']

#: CameraInfo ``distortion_model`` names this module can undistort keypoints for.
DISTORTION_MODELS: tuple[str, ...] = ('plumb_bob', 'rational_polynomial', 'equidistant')
# How many ``d`` coefficients OpenCV's undistortion takes for each model (cv2.undistortPoints:
# k1 k2 p1 p2 [k3 [k4 k5 k6 [s1..s4 [tx ty]]]]; cv2.fisheye: k1..k4).
_COEFFICIENT_COUNTS: dict[str, tuple[int, ...]] = {'plumb_bob': (4, 5, 8, 12, 14),
                                                   'rational_polynomial': (4, 5, 8, 12, 14), 'equidistant': (4,)}


def _field(message: Any, *names: str) -> Any:
    for name in names:
        if isinstance(message, Mapping):
            if name in message:
                return message[name]
        elif hasattr(message, name):
            return getattr(message, name)
    return None


def _coefficients(values: Any) -> tuple[float, ...]:
    """CameraInfo ``d`` as a tuple; all zeros (a rectified or ideal camera) as the empty tuple."""
    try:
        coefficients = tuple(float(v) for v in (values if values is not None else ()))
    except (TypeError, ValueError) as err:
        msg = f'camera info d must hold numbers, got {values!r}'
        raise IntrinsicsError(msg) from err
    return coefficients if any(coefficients) else ()


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics (pixels) of a ``width`` x ``height`` image, plus lens distortion.

    ``distortion`` holds the CameraInfo ``d`` coefficients of ``distortion_model``
    (empty: an ideal pinhole, keypoints are used as they are). ``cx``/``cy`` follow the
    OpenCV convention (the centre of the top-left pixel is (0, 0)).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    distortion: tuple[float, ...] = ()
    distortion_model: str = 'plumb_bob'

    def __post_init__(self) -> None:
        values = (self.fx, self.fy, self.cx, self.cy)
        if not all(isinstance(v, (int, float, np.floating, np.integer)) and math.isfinite(float(v)) for v in values):
            msg = (f'camera intrinsics must be finite numbers, got fx={self.fx}, fy={self.fy}, '
                   f'cx={self.cx}, cy={self.cy}')
            raise IntrinsicsError(msg)
        if self.fx <= 0 or self.fy <= 0:
            msg = f'camera focal lengths must be positive, got fx={self.fx}, fy={self.fy} (an uncalibrated CameraInfo?)'
            raise IntrinsicsError(msg)
        for name in ('width', 'height'):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value <= 0:
                msg = f'camera {name} must be a positive integer, got {value!r}'
                raise IntrinsicsError(msg)
        if not (-self.width <= self.cx <= 2 * self.width and -self.height <= self.cy <= 2 * self.height):
            msg = (f'principal point ({self.cx}, {self.cy}) is far outside the {self.width}x{self.height} image: '
                   'intrinsics of another resolution?')
            raise IntrinsicsError(msg)
        if not all(math.isfinite(float(v)) for v in self.distortion):
            msg = f'distortion coefficients must be finite, got {self.distortion}'
            raise IntrinsicsError(msg)
        if any(self.distortion) and self.distortion_model not in DISTORTION_MODELS:
            msg = (f'distortion model {self.distortion_model!r} is not supported; expected one of '
                   f'{", ".join(DISTORTION_MODELS)} (or rectified images with zero distortion)')
            raise IntrinsicsError(msg)
        counts = _COEFFICIENT_COUNTS.get(self.distortion_model, ())
        if any(self.distortion) and len(self.distortion) not in counts:
            # Checked here, once: OpenCV would refuse these in every undistort call, failing every query.
            msg = (f'{self.distortion_model} distortion needs {" or ".join(map(str, counts))} coefficients, '
                   f'got {len(self.distortion)}')
            raise IntrinsicsError(msg)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_camera_info(cls, message: Any) -> CameraIntrinsics:
        """From a ``sensor_msgs/CameraInfo``-like object or mapping (``k`` row-major 3x3).

        Binning (``binning_x``/``binning_y`` > 1) divides the calibration to the size of
        the published images; the region of interest is ignored (full frames assumed).
        """
        k = _field(message, 'k', 'K')
        width, height = _field(message, 'width'), _field(message, 'height')
        if k is None or width is None or height is None:
            msg = 'camera info needs k (9 values), width and height'
            raise IntrinsicsError(msg)
        try:
            matrix = np.asarray(k, dtype=np.float64).reshape(3, 3)
        except (TypeError, ValueError) as err:
            msg = f'camera info k must hold 9 numbers (row-major 3x3), got {k!r}'
            raise IntrinsicsError(msg) from err
        try:
            bx, by = (max(int(_field(message, name) or 0), 1) for name in ('binning_x', 'binning_y'))
            width, height = int(width), int(height)
        except (TypeError, ValueError) as err:
            msg = f'camera info width, height and binning must be integers, got {width!r}, {height!r} ({err})'
            raise IntrinsicsError(msg) from err
        d = _field(message, 'd', 'D')
        model = _field(message, 'distortion_model') or 'plumb_bob'
        intrinsics = cls(fx=float(matrix[0, 0]), fy=float(matrix[1, 1]), cx=float(matrix[0, 2]),
                         cy=float(matrix[1, 2]), width=width, height=height,
                         distortion=_coefficients(d),
                         distortion_model=str(model))
        if bx > 1 or by > 1:
            return intrinsics.scaled(width // bx, height // by)
        return intrinsics

    @classmethod
    def from_manifest(cls, manifest: Mapping[str, Any] | str | os.PathLike[str]) -> CameraIntrinsics:
        """From a simulated bag's manifest: the parsed JSON, its ``camera`` block, or its path."""
        if isinstance(manifest, (str, os.PathLike)):
            path = Path(manifest)
            try:
                manifest = json.loads(path.read_text(encoding='utf-8'))
            except (OSError, ValueError) as err:
                msg = f'{path}: cannot read the manifest: {err}'
                raise IntrinsicsError(msg) from err
        if not isinstance(manifest, Mapping):
            msg = f'manifest must be a mapping, got {type(manifest).__name__}'
            raise IntrinsicsError(msg)
        camera = manifest.get('camera', manifest)
        missing = [key for key in ('fx', 'fy', 'cx', 'cy', 'width', 'height') if key not in camera]
        if missing:
            msg = f'manifest camera block lacks {", ".join(missing)}'
            raise IntrinsicsError(msg)
        return cls(fx=float(camera['fx']), fy=float(camera['fy']), cx=float(camera['cx']), cy=float(camera['cy']),
                   width=int(camera['width']), height=int(camera['height']))

    # ------------------------------------------------------------------ use
    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K (float64)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, width: int, height: int) -> CameraIntrinsics:
        """The same camera for images resized to ``width`` x ``height`` (binning, decimation)."""
        sx, sy = width / self.width, height / self.height
        # Pixel centres: x' + 0.5 = (x + 0.5) * s.
        return CameraIntrinsics(fx=self.fx * sx, fy=self.fy * sy, cx=(self.cx + 0.5) * sx - 0.5,
                                cy=(self.cy + 0.5) * sy - 0.5, width=int(width), height=int(height),
                                distortion=self.distortion, distortion_model=self.distortion_model)

    def check_image(self, width: int, height: int) -> None:
        """Raise :class:`IntrinsicsError` unless these intrinsics are for a ``width`` x ``height`` image."""
        if (width, height) != (self.width, self.height):
            msg = (f'camera intrinsics are for {self.width}x{self.height} images but the features come from '
                   f'{width}x{height} images; use CameraIntrinsics.scaled({width}, {height}) if the image was resized')
            raise IntrinsicsError(msg)

    def undistort(self, points: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) of an ideal pinhole with the same K (unchanged without distortion)."""
        if not any(self.distortion) or len(points) == 0:
            return points
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 1, 2)
        coefficients = np.asarray(self.distortion, dtype=np.float64)
        if self.distortion_model == 'equidistant':
            out = cv2.fisheye.undistortPoints(pts, self.matrix, coefficients, P=self.matrix)
        else:
            out = cv2.undistortPoints(pts, self.matrix, coefficients, P=self.matrix)
        return out.reshape(-1, 2).astype(np.float32)

    def as_dict(self) -> dict[str, Any]:
        """fx, fy, cx, cy, width, height (and distortion when present), e.g. for a map manifest."""
        out: dict[str, Any] = {'fx': self.fx, 'fy': self.fy, 'cx': self.cx, 'cy': self.cy, 'width': self.width,
                               'height': self.height}
        if any(self.distortion):
            out |= {'distortion': list(self.distortion), 'distortion_model': self.distortion_model}
        return out
