"""Turn vpr_node's ~/candidates clouds into GTSAM-style BetweenFactor edges, with numpy alone.

    python examples/loop_closure_consumer.py --ros-args -r candidates:=/vpr_node/candidates

Each :class:`BetweenFactor` links the query keyframe (``key1``: its place id in a slam map,
-1 in localize mode; and its stamp) to a matched place (``key2``, stamp) with the relative
pose of the place's robot base in the query's base frame (the cloud's ``bqx``..``bqw`` and
``btx``..``btz``: through the node's ``camera_to_base``) and its covariance (``var_tx``..
``var_yaw``). Only rows that are verified *and* consistent by default (one false loop
closure can wreck a pose graph), and only rows with a pose (an ``essential`` or
``rotation`` verification; without intrinsics a row has inliers but no pose).

Two views give a translation direction, not a length. Pass ``query_position`` (the
query's position in the map's frame, e.g. the pose graph's current estimate of that
node) and the length is the distance to the place's position: translation = length x
direction, with variance length^2 x the direction's plus ``length_sigma_m``^2. Without
it (or for a rotation-only row) the translation is zero with variance 1e6: a rotation
constraint only. The covariance is in GTSAM's Pose3 tangent order, [roll, pitch, yaw, x,
y, z] (rotation first; ROS messages use [x, y, z, roll, pitch, yaw]), ready for
``gtsam.noiseModel.Gaussian.Covariance``; gtsam itself is not needed here.
"""

# No `from __future__ import annotations`: the tests load this file with importlib and no
# sys.modules entry, where dataclasses cannot resolve string annotations.
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

UNKNOWN_VARIANCE = 1e6  # the node's value for what an edge does not know
_KINDS = {5: '<i4', 6: '<u4', 7: '<f4'}  # PointField INT32, UINT32, FLOAT32


@dataclass(frozen=True)
class Pose3:
    """A relative pose, as gtsam.Pose3 holds it: rotation (quaternion x, y, z, w) and translation (m)."""

    rotation_xyzw: tuple[float, float, float, float]
    translation: tuple[float, float, float]


@dataclass(frozen=True)
class BetweenFactor:
    """One loop-closure edge, as gtsam.BetweenFactorPose3(key1, key2, measured, noise) takes it."""

    key1: int  # the query's place id (slam), -1 in localize mode
    key2: int  # the matched place's id
    stamp1_ns: int
    stamp2_ns: int
    measured: Pose3
    covariance: tuple[tuple[float, ...], ...]  # 6x6, GTSAM order [roll, pitch, yaw, x, y, z]
    score: float  # the similarity
    inliers: int


def rows(cloud: Any) -> np.ndarray:
    """The cloud's points as a numpy structured array, fields by name (any order, extra fields kept)."""
    layout = np.dtype({'names': [f.name for f in cloud.fields], 'formats': [_KINDS[f.datatype] for f in cloud.fields],
                       'offsets': [f.offset for f in cloud.fields], 'itemsize': cloud.point_step})
    return np.frombuffer(bytes(cloud.data), dtype=layout, count=cloud.width * cloud.height)


def between_factors(cloud: Any, *, query_position: Sequence[float] | None = None, verified_only: bool = True,
                    consistent_only: bool = True, min_similarity: float = 0.0,
                    length_sigma_m: float = 1.0) -> list[BetweenFactor]:
    """The edges of one ~/candidates cloud (rows with a pose; verified and consistent ones by default)."""
    points = rows(cloud)
    keep = (points['similarity'] >= min_similarity) & np.isfinite(points['var_yaw'])
    if verified_only:
        keep &= points['verified'] == 1
    if consistent_only:
        keep &= points['consistent'] == 1
    query_stamp = cloud.header.stamp.sec * 10**9 + cloud.header.stamp.nanosec
    factors = []
    for r in points[keep]:
        direction = np.array([r['btx'], r['bty'], r['btz']], dtype=np.float64)
        place = np.array([r['x'], r['y'], r['z']], dtype=np.float64)
        translation, translation_variance = np.zeros(3), np.full(3, UNKNOWN_VARIANCE)
        if query_position is not None and np.isfinite(direction).all() and np.isfinite(place).all():
            length = float(np.linalg.norm(place - np.asarray(query_position, dtype=np.float64)))
            translation = length * direction
            translation_variance = length ** 2 * np.array([r['var_tx'], r['var_ty'], r['var_tz']]) + length_sigma_m ** 2
        diagonal = [float(r['var_roll']), float(r['var_pitch']), float(r['var_yaw']), *map(float, translation_variance)]
        covariance = tuple(tuple(diagonal[i] if i == j else 0.0 for j in range(6)) for i in range(6))
        rotation = tuple(float(r[f'bq{a}']) for a in 'xyzw')
        factors.append(BetweenFactor(
            key1=int(r['query_place_id']), key2=int(r['place_id']), stamp1_ns=query_stamp,
            stamp2_ns=int(r['place_stamp_sec']) * 10**9 + int(r['place_stamp_nanosec']),
            measured=Pose3(rotation, tuple(float(v) for v in translation)), covariance=covariance,
            score=float(r['similarity']), inliers=int(r['inliers'])))
    return factors


def _describe(factor: BetweenFactor) -> str:
    x, y, z, w = factor.measured.rotation_xyzw
    yaw = math.degrees(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
    sigma = math.degrees(math.sqrt(factor.covariance[2][2]))
    return (f'{factor.key1} -> {factor.key2}: yaw {yaw:+.1f} deg (sigma {sigma:.1f}), {factor.inliers} inliers, '
            f'similarity {factor.score:.3f}')


def main() -> None:
    import rclpy
    from sensor_msgs.msg import PointCloud2

    rclpy.init()
    node = rclpy.create_node('loop_closure_consumer')
    node.create_subscription(PointCloud2, 'candidates',
                             lambda cloud: [print(_describe(f)) for f in between_factors(cloud)], 10)
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
