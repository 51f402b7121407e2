"""Synthetic two-camera scenes with a known relative pose, for the relative-pose tests and bench.

A query camera at the origin and a place camera turned by ``yaw_deg`` (left positive, about
the up axis) with its centre at (``lateral_m`` right, 0, ``forward_m`` ahead) in the query
camera's optical frame (x right, y down, z forward), the convention of
:mod:`fe_fusion_vpr_ros.verification.geometry`. The points are drawn uniformly over the
query image at depths of 5-40 m and kept where the place camera sees them too, then
projected with ``cv2.projectPoints`` into both images, with Gaussian pixel noise. Seeded:
the same arguments give the same scene.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from fe_fusion_vpr_ros.verification import CameraIntrinsics

__all__ = ['CAMERA', 'TwoViewScene', 'add_outliers', 'angle_deg', 'direction_error_deg', 'rotation_error_deg',
           'two_view_scene']

#: The simulator's event camera (346 x 260, 243 px focal length), the camera the package is measured with.
CAMERA = CameraIntrinsics(243.0, 243.0, 172.5, 129.5, 346, 260)


@dataclass(frozen=True)
class TwoViewScene:
    """Matched pixel coordinates of one scene in both cameras, and the true pose of the place camera."""

    query_points: np.ndarray  # (N, 2) pixels in the query image
    place_points: np.ndarray  # (N, 2) pixels in the place image, row for row
    r_qp: np.ndarray  # 3x3 orientation of the place camera in the query camera frame
    centre: np.ndarray  # (3,) place camera centre in the query camera frame, metres

    @property
    def direction(self) -> np.ndarray | None:
        """The unit direction of the place camera's centre; None at zero baseline."""
        norm = float(np.linalg.norm(self.centre))
        return self.centre / norm if norm > 0 else None


def _rotation(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """R_qp of a place camera turned left by yaw_deg (about the optical -y, up, axis), then up by pitch_deg."""
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    yaw = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])
    c, s = math.cos(math.radians(pitch_deg)), math.sin(math.radians(pitch_deg))
    pitch = np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])  # about the optical x axis, nose up
    return yaw @ pitch


def two_view_scene(yaw_deg: float, lateral_m: float, forward_m: float, *, pitch_deg: float = 0.0,
                   points: int = 400, noise_px: float = 0.5, seed: int = 0, camera: CameraIntrinsics = CAMERA,
                   depth_m: tuple[float, float] = (5.0, 40.0)) -> TwoViewScene:
    """``points`` scene points seen by both cameras, projected with ``noise_px`` pixel noise (see the module).

    ``pitch_deg`` tilts the place camera up as well (a motion off the ground plane).
    """
    rng = np.random.default_rng(seed)
    r_qp, centre = _rotation(yaw_deg, pitch_deg), np.array([lateral_m, 0.0, forward_m])
    k = camera.matrix
    r_pq = r_qp.T
    rvec = cv2.Rodrigues(r_pq)[0]
    tvec = -r_pq @ centre  # X_place = R_pq (X_query - centre)
    kept: list[np.ndarray] = []
    while sum(len(part) for part in kept) < points:
        draw = 4 * points
        u, v = rng.uniform(0, camera.width, draw), rng.uniform(0, camera.height, draw)
        z = rng.uniform(*depth_m, draw)
        world = np.c_[(u - camera.cx) / camera.fx * z, (v - camera.cy) / camera.fy * z, z]
        in_place = (world - centre) @ r_pq.T
        pixels = cv2.projectPoints(world, rvec, tvec, k, None)[0].reshape(-1, 2)
        seen = ((in_place[:, 2] > 0.5) & (pixels[:, 0] >= 0) & (pixels[:, 0] < camera.width)
                & (pixels[:, 1] >= 0) & (pixels[:, 1] < camera.height))
        kept.append(world[seen])
    world = np.concatenate(kept)[:points]
    query = cv2.projectPoints(world, np.zeros(3), np.zeros(3), k, None)[0].reshape(-1, 2)
    place = cv2.projectPoints(world, rvec, tvec, k, None)[0].reshape(-1, 2)
    query = query + rng.normal(0.0, noise_px, query.shape)
    place = place + rng.normal(0.0, noise_px, place.shape)
    return TwoViewScene(query, place, r_qp, centre)


def add_outliers(scene: TwoViewScene, count: int, *, seed: int = 0,
                 camera: CameraIntrinsics = CAMERA) -> TwoViewScene:
    """The scene with ``count`` wrong matches (independent uniform pixels in both images) appended."""
    rng = np.random.default_rng(seed)

    def uniform() -> np.ndarray:
        return np.c_[rng.uniform(0, camera.width, count), rng.uniform(0, camera.height, count)]

    return TwoViewScene(np.r_[scene.query_points, uniform()], np.r_[scene.place_points, uniform()], scene.r_qp,
                        scene.centre)


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (degrees) between two vectors."""
    cosine = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(min(max(cosine, -1.0), 1.0)))


def rotation_error_deg(estimated: np.ndarray, truth: np.ndarray) -> float:
    """Angle (degrees) of the rotation taking ``truth`` to ``estimated`` (3x3 matrices)."""
    cosine = (float(np.trace(truth.T @ estimated)) - 1.0) / 2.0
    return math.degrees(math.acos(min(max(cosine, -1.0), 1.0)))


def direction_error_deg(translation: tuple[float, float, float] | None, scene: TwoViewScene) -> float:
    """Angle (degrees) between an estimated translation direction and the scene's; NaN if either is missing."""
    truth = scene.direction
    if translation is None or truth is None:
        return math.nan
    return angle_deg(np.asarray(translation, dtype=np.float64), truth)
