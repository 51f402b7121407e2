"""Position messages -> plain values: ``NavSatFix`` fixes and ``Odometry``/``PoseStamped`` poses.

Works on rclpy and rosbags message objects alike (duck-typed: only the field attributes are
read). :data:`POSITION_MESSAGE_TYPES` tells which kind of position each supported type
carries: ``'geo'`` (WGS-84 latitude/longitude, read by :func:`navsatfix_to_fix`) or
``'metric'`` (a pose in a metric frame, read by :func:`pose_message_to_pose`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from msg_adapters.errors import MessageAdapterError
from msg_adapters.stamp import stamp_to_ns

__all__ = ['GeoFix', 'POSITION_MESSAGE_TYPES', 'StampedPose', 'navsatfix_to_fix', 'pose_message_to_pose',
           'transform_message_to_rigid']

#: Supported position message types -> ``'geo'`` (NavSatFix) or ``'metric'`` (a pose).
POSITION_MESSAGE_TYPES: dict[str, str] = {
    'sensor_msgs/msg/NavSatFix': 'geo',
    'nav_msgs/msg/Odometry': 'metric',
    'geometry_msgs/msg/PoseStamped': 'metric',
    'geometry_msgs/msg/PoseWithCovarianceStamped': 'metric',
}


@dataclass(frozen=True)
class GeoFix:
    """One WGS-84 fix: degrees, metres above the ellipsoid (NaN when the receiver gives none)."""

    stamp_ns: int
    latitude: float
    longitude: float
    altitude: float


@dataclass(frozen=True)
class StampedPose:
    """One pose in ``frame_id``: position (x, y, z) in metres, orientation quaternion (x, y, z, w)."""

    stamp_ns: int
    position: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    frame_id: str


def _field(msg: Any, path: str) -> Any:
    """The attribute at dotted ``path``, or raise naming the message type and the field."""
    value = msg
    names = path.split('.')
    for depth, name in enumerate(names, start=1):
        try:
            value = getattr(value, name)
        except AttributeError:
            text = f'{type(msg).__name__}.{".".join(names[:depth])} is missing (reading {path})'
            raise MessageAdapterError(text) from None
    return value


def _finite(msg: Any, path: str, *, allow_nan: bool = False) -> float:
    """The float at ``path``; raise naming it unless it is finite (or NaN, with ``allow_nan``)."""
    raw = _field(msg, path)
    try:
        value = float(raw)
    except (TypeError, ValueError):
        value = math.inf  # reported below, as any other unusable value
    if not (math.isfinite(value) or (allow_nan and math.isnan(value))):
        expected = 'a finite number or NaN' if allow_nan else 'a finite number'
        raise MessageAdapterError(f'{type(msg).__name__}.{path} must be {expected}, got {raw!r}')
    return value


def navsatfix_to_fix(msg: Any) -> GeoFix | None:
    """The fix of a ``sensor_msgs/NavSatFix``, or None when ``status.status < 0``.

    Negative statuses are NO_FIX (-1) and, in Jazzy, UNKNOWN (-2, the default of an unset
    message): neither says the coordinates are valid. Latitude and longitude must be finite
    and in range. A NaN altitude is kept as NaN: the message definition uses NaN for "no
    altitude", and turning it into 0.0 would put the fix at the ellipsoid surface;
    :func:`fe_fusion_vpr_ros.positions.geo_track` fills it. An infinite altitude is an error.
    """
    if int(_field(msg, 'status.status')) < 0:
        return None
    latitude, longitude = _finite(msg, 'latitude'), _finite(msg, 'longitude')
    if abs(latitude) > 90.0 or abs(longitude) > 180.0:
        text = (f'{type(msg).__name__}.latitude/longitude ({latitude}, {longitude}) out of range: '
                'expected degrees within [-90, 90] and [-180, 180]')
        raise MessageAdapterError(text)
    altitude = _finite(msg, 'altitude', allow_nan=True)
    return GeoFix(stamp_to_ns(_field(msg, 'header.stamp')), latitude, longitude, altitude)


def pose_message_to_pose(msg: Any) -> StampedPose:
    """The pose of an ``Odometry`` / ``PoseWithCovarianceStamped`` (``pose.pose``) or ``PoseStamped`` (``pose``).

    Every coordinate must be finite. The quaternion is passed through as received (not
    normalised; some drivers send all zeros for "no orientation").
    """
    # Odometry and PoseWithCovarianceStamped wrap the Pose in a PoseWithCovariance.
    prefix = 'pose.pose' if hasattr(_field(msg, 'pose'), 'pose') else 'pose'
    position = tuple(_finite(msg, f'{prefix}.position.{axis}') for axis in 'xyz')
    orientation = tuple(_finite(msg, f'{prefix}.orientation.{axis}') for axis in 'xyzw')
    return StampedPose(stamp_to_ns(_field(msg, 'header.stamp')), position, orientation,
                       str(_field(msg, 'header.frame_id')))


def transform_message_to_rigid(msg: Any) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """Translation and rotation (x, y, z, w) of a ``geometry_msgs/TransformStamped`` (``transform``).

    Every number must be finite; the quaternion is passed through as received (the
    consumer checks that it is a rotation).
    """
    translation = tuple(_finite(msg, f'transform.translation.{axis}') for axis in 'xyz')
    rotation = tuple(_finite(msg, f'transform.rotation.{axis}') for axis in 'xyzw')
    return translation, rotation
