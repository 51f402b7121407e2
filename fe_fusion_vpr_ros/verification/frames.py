"""The camera's mounting on the robot: relative poses from the optical frame to the base frame.

Verification (:mod:`.geometry`) gives the place camera's pose in the query camera's
OpenCV optical frame (x right, y down, z forward). A pose graph wants it in the robot's
base frame (REP 103: x forward, y left, z up). :class:`CameraMounting` is the
``camera_to_base`` extrinsics, T_bc: a vector in camera coordinates maps to base
coordinates as v_b = R_bc v_c + t_bc. The same camera is mounted the same way on the
robot at the query and at the place, so the place base in the query base frame is

    T_{Bq,Bp} = T_bc T_{Cq,Cp} T_bc^-1:  R_b = R_bc R_qp R_bc^T,
    t_b = s R_bc t + t_bc - R_b t_bc

with t the unit direction of the place camera's centre in the query camera frame and s
its unknown (monocular) distance. :meth:`CameraMounting.to_base` gives R_b and the unit
direction R_bc t (the camera centre's displacement, in the query base's axes), which is
the base origin's direction exactly when the camera sits at the base origin (t_bc = 0, the
default); :meth:`CameraMounting.base_translation` adds the lever arm once a scale s is
known (e.g. from the map positions).

The default, :data:`OPTICAL_TO_BASE`, is a forward-looking camera at the base origin:
optical z forward is base x, optical x right is base -y, optical y down is base -z
(quaternion (-0.5, 0.5, -0.5, 0.5), ROS's camera_link -> camera_optical_frame).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fe_fusion_vpr_ros.verification.errors import VerificationError
from fe_fusion_vpr_ros.verification.geometry import quaternion_to_rotation, rotation_to_quaternion

__all__ = ['OPTICAL_TO_BASE', 'UNIT_TOLERANCE', 'CameraMounting', 'base_yaw']

#: R_bc of a forward-looking camera (x, y, z, w): the optical frame's axes in REP 103 base axes.
OPTICAL_TO_BASE: tuple[float, float, float, float] = (-0.5, 0.5, -0.5, 0.5)
#: How far a mounting quaternion's norm may be from 1 (a rounded YAML value) before it is not a rotation.
UNIT_TOLERANCE = 1e-3


@dataclass(frozen=True)
class CameraMounting:
    """``camera_to_base``: the camera's optical frame in the robot's base frame (see the module docstring).

    ``rotation`` (x, y, z, w) must be a unit quaternion within :data:`UNIT_TOLERANCE` (it is
    renormalized); anything else, or a NaN, raises :class:`VerificationError`: a mounting
    that is not a rigid transform would bend every edge.
    """

    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation: tuple[float, float, float, float] = OPTICAL_TO_BASE

    def __post_init__(self) -> None:
        try:
            values = np.asarray([*self.translation, *self.rotation], dtype=np.float64)
        except (TypeError, ValueError) as err:
            msg = f'camera_to_base: expected numbers, got {self.translation!r}, {self.rotation!r}'
            raise VerificationError(msg) from err
        if values.shape != (7,) or not np.isfinite(values).all():
            msg = (f'camera_to_base: expected 3 finite translation and 4 finite rotation numbers, got '
                   f'{self.translation!r}, {self.rotation!r}')
            raise VerificationError(msg)
        translation, rotation = tuple(float(v) for v in values[:3]), tuple(float(v) for v in values[3:])
        norm = math.sqrt(sum(v * v for v in rotation))
        if abs(norm - 1.0) > UNIT_TOLERANCE:
            msg = (f'camera_to_base rotation {rotation}: norm {norm:.6g} is not 1 (within {UNIT_TOLERANCE:g}): '
                   'not a rotation quaternion (x, y, z, w)')
            raise VerificationError(msg)
        object.__setattr__(self, 'translation', translation)
        object.__setattr__(self, 'rotation', tuple(v / norm for v in rotation))

    @property
    def is_default(self) -> bool:
        """The forward-looking camera at the base origin (today's assumption when nothing is set)."""
        return self.translation == (0.0, 0.0, 0.0) and np.allclose(self.rotation, OPTICAL_TO_BASE, atol=1e-9)

    def to_base(self, rotation: tuple[float, float, float, float] | None,
                translation: tuple[float, float, float] | None,
                ) -> tuple[tuple[float, float, float, float] | None, tuple[float, float, float] | None]:
        """R_b (x, y, z, w) and the unit direction R_bc t of an optical relative pose; None stays None."""
        r_bc = quaternion_to_rotation(self.rotation)
        base_rotation = None if rotation is None else rotation_to_quaternion(
            r_bc @ quaternion_to_rotation(rotation) @ r_bc.T)
        if translation is None:
            return base_rotation, None
        direction = r_bc @ np.asarray(translation, dtype=np.float64)
        direction /= np.linalg.norm(direction)
        return base_rotation, (float(direction[0]), float(direction[1]), float(direction[2]))

    def base_translation(self, base_rotation: tuple[float, float, float, float],
                         base_direction: tuple[float, float, float], scale: float) -> tuple[float, float, float]:
        """t_b = scale * direction + t_bc - R_b t_bc: the place base origin in the query base frame.

        ``scale`` is the distance between the two camera centres (unknown to verification;
        from the map positions, say). With the camera at the base origin this is just
        ``scale * direction``.
        """
        lever = np.asarray(self.translation)
        offset = scale * np.asarray(base_direction) + lever - quaternion_to_rotation(base_rotation) @ lever
        return (float(offset[0]), float(offset[1]), float(offset[2]))


def base_yaw(rotation: tuple[float, float, float, float]) -> float:
    """The yaw (rad, about base z, left positive) of a rotation in the base frame (x, y, z, w)."""
    x, y, z, w = rotation
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
