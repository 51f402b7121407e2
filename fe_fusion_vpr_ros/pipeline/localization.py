"""A pose for a localization filter from one query's candidates (localize mode's ``~/pose``).

:func:`estimate_pose` takes, of the *verified* candidates whose place has a position, the
one with the most inliers (the place sharing the most geometry with the query: the nearest
one; ties go to the better-ranked), and gives the query that place's position, with a
covariance from the match quality. The ranking alone would do worse with sequence
matching, whose best line may end a place or two beside the nearest one. Monocular
verification has no metric scale, so the query's offset from the place is not
observable: the estimate says "the robot is near this mapped place", and the position
standard deviation ``sigma_m`` (the ``pose_sigma_m`` setting, of the order of the spacing
of mapped places) expresses that.

Covariance (row-major 6x6, x, y, z, rotation about x, y, z, as in
``geometry_msgs/PoseWithCovariance``), diagonal, with ``scale = sqrt(min_inliers / inliers)``
(<= 1, so a match with more inliers than needed is trusted more, down to
``scale = 0.25`` at 16 times the threshold):

- position: ``(sigma_m * scale)**2`` on x, y and z;
- orientation, when the place's orientation and the relative rotation in the base frame
  (:attr:`Candidate.base_rotation`, through the ``camera_to_base`` mounting) are both
  known. The orientation is the place's turned back by the verified rotation of the place's
  base in the query's base frame (q_query = q_place * conj(R_b)), so a camera mounted at any
  angle gives the base's orientation, not the camera's. Its covariance is that edge's own
  roll, pitch and yaw variances (:attr:`Candidate.variances`, calibrated per verification
  method, modality and inlier count by ``bench/bench_edge_uncertainty.py``), a small
  rotation error in the query's base frame, turned into the map frame's axes as
  ``geometry_msgs`` wants them (R_wq diag(var) R_wq^T: the 3x3 block is no longer diagonal
  once roll and pitch variances differ and the robot is turned). The map place's own
  orientation is taken as exact. A candidate without per-edge variances gets
  ``(sigma_rad * scale)**2`` on all three axes;
- orientation otherwise: the place's orientation (identity when unknown) with variance
  :data:`UNKNOWN_VARIANCE` on the three rotation axes, i.e. "do not fuse the orientation".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fe_fusion_vpr_ros.pipeline.keyframes import Candidate
from fe_fusion_vpr_ros.verification import UNKNOWN_VARIANCE
from fe_fusion_vpr_ros.verification.geometry import quaternion_to_rotation

__all__ = ['UNKNOWN_VARIANCE', 'PoseEstimate', 'estimate_pose']

_MIN_SCALE = 0.25


@dataclass(frozen=True)
class PoseEstimate:
    """Where the query is, from one verified candidate; see the module docstring."""

    place_id: int
    place_stamp_ns: int
    inliers: int
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]  # x, y, z, w
    covariance: tuple[float, ...]  # 36 values, row-major 6x6
    orientation_known: bool


def _multiply(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
    """Hamilton product a * b of quaternions (x, y, z, w)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def estimate_pose(candidates: Sequence[Candidate], *, min_inliers: int, sigma_m: float,
                  sigma_rad: float) -> PoseEstimate | None:
    """The pose from the verified candidate with a position and the most inliers; None when there is none."""
    verified = [c for c in candidates if c.verified and c.position is not None and c.inliers > 0]
    if not verified:
        return None
    best = max(verified, key=lambda c: c.inliers)  # the first of the most: ties keep the ranking's order
    scale = max(_MIN_SCALE, math.sqrt(min(1.0, min_inliers / best.inliers)))
    orientation_known = best.orientation is not None and best.base_rotation is not None
    orientation = best.orientation if best.orientation is not None else (0.0, 0.0, 0.0, 1.0)
    if orientation_known:
        # R_b is the place base in the query base frame (R_wq^T R_wp): R_wq = R_wp R_b^T.
        x, y, z, w = best.base_rotation
        orientation = _multiply(orientation, (-x, -y, -z, w))
    covariance = np.zeros((6, 6))
    covariance[:3, :3] = np.eye(3) * (sigma_m * scale) ** 2
    if orientation_known and best.variances is not None:
        to_map = quaternion_to_rotation(orientation)  # the query base's axes in the map frame
        covariance[3:, 3:] = to_map @ np.diag(best.variances[3:]) @ to_map.T
    else:
        covariance[3:, 3:] = np.eye(3) * ((sigma_rad * scale) ** 2 if orientation_known else UNKNOWN_VARIANCE)
    return PoseEstimate(place_id=best.place_id, place_stamp_ns=best.stamp_ns, inliers=best.inliers,
                        position=tuple(float(v) for v in best.position),
                        orientation=tuple(float(v) for v in orientation),
                        covariance=tuple(float(v) for v in covariance.reshape(-1)),
                        orientation_known=orientation_known)
