"""camera_to_base (verification/frames.py): optical relative poses in the robot's base frame, checked by hand.

Expected values are written out from the axes (REP 103 base: x forward, y left, z up;
optical: x right, y down, z forward), not computed by the code under test.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from fe_fusion_vpr_ros.errors import ConfigError
from fe_fusion_vpr_ros.pipeline import PipelineConfig, mounting_note
from fe_fusion_vpr_ros.verification import (
    OPTICAL_TO_BASE,
    CameraMounting,
    VerificationError,
    base_yaw,
    quaternion_to_rotation,
)

_S = math.sqrt(0.5)


def _close(actual: tuple[float, ...] | None, expected: tuple[float, ...]) -> None:
    assert actual is not None
    np.testing.assert_allclose(actual, expected, atol=1e-12)


def _same_rotation(actual: tuple[float, ...] | None, expected: tuple[float, ...]) -> None:
    """q and -q are one rotation: compare matrices."""
    assert actual is not None
    np.testing.assert_allclose(quaternion_to_rotation(actual), quaternion_to_rotation(expected), atol=1e-12)


def test_the_default_is_a_forward_looking_camera_at_the_base_origin() -> None:
    mounting = CameraMounting()
    assert mounting.is_default and mounting.translation == (0.0, 0.0, 0.0)
    # Columns: optical x (right) is base -y, optical y (down) is base -z, optical z (forward) is base x.
    np.testing.assert_allclose(quaternion_to_rotation(OPTICAL_TO_BASE), [[0, 0, 1], [-1, 0, 0], [0, -1, 0]],
                               atol=1e-12)


def test_an_optical_yaw_is_a_yaw_about_base_z_and_an_optical_tilt_a_pitch() -> None:
    mounting = CameraMounting()
    # Place camera turned 90 deg left: about the optical up axis, -y.
    left = (0.0, -_S, 0.0, _S)
    rotation, direction = mounting.to_base(left, (0.0, 0.0, 1.0))
    _same_rotation(rotation, (0.0, 0.0, _S, _S))  # +90 deg about base z
    assert base_yaw(rotation) == pytest.approx(math.pi / 2)
    _close(direction, (1.0, 0.0, 0.0))  # straight ahead of the camera is ahead of the base
    # Tilted 20 deg about the optical x axis (right) is 20 deg about base -y.
    half = math.radians(10.0)
    tilt, right = mounting.to_base((math.sin(half), 0.0, 0.0, math.cos(half)), (1.0, 0.0, 0.0))
    _same_rotation(tilt, (0.0, -math.sin(half), 0.0, math.cos(half)))
    _close(right, (0.0, -1.0, 0.0))  # the camera's right is the base's -y
    assert mounting.to_base(None, None) == (None, None)
    rotation_only = mounting.to_base(left, None)
    assert rotation_only[1] is None and rotation_only[0] is not None


def test_a_camera_looking_left_maps_its_forward_to_base_y_and_keeps_the_yaw() -> None:
    # Mounted turned 90 deg left on the base: R_bc = Rz(90) R_default, columns written out by hand.
    r_bc = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], dtype=float)  # x_opt -> x, y_opt -> -z, z_opt -> y
    w = math.sqrt(1.0 + np.trace(r_bc)) / 2
    q = ((r_bc[2, 1] - r_bc[1, 2]) / (4 * w), (r_bc[0, 2] - r_bc[2, 0]) / (4 * w), (r_bc[1, 0] - r_bc[0, 1]) / (4 * w),
         w)
    mounting = CameraMounting(rotation=q)
    assert not mounting.is_default
    rotation, direction = mounting.to_base((0.0, -_S, 0.0, _S), (0.0, 0.0, 1.0))
    _close(direction, (0.0, 1.0, 0.0))
    assert base_yaw(rotation) == pytest.approx(math.pi / 2)  # the camera's up is still the base's up


def test_the_lever_arm_moves_the_base_origin_once_the_scale_is_known() -> None:
    # Camera 1 m ahead of the base origin; the place 2 m straight ahead of the query camera, turned 90 deg left.
    mounting = CameraMounting(translation=(1.0, 0.0, 0.0))
    rotation, direction = mounting.to_base((0.0, -_S, 0.0, _S), (0.0, 0.0, 1.0))
    # Place camera at (3, 0, 0); its base is 1 m behind it along the place's x, which is the query's y.
    _close(mounting.base_translation(rotation, direction, 2.0), (3.0, -1.0, 0.0))
    _close(CameraMounting().base_translation(rotation, direction, 2.0), (2.0, 0.0, 0.0))


def test_a_mounting_that_is_no_rotation_is_refused_naming_the_parameters() -> None:
    with pytest.raises(VerificationError, match='norm 2 is not 1'):
        CameraMounting(rotation=(0.0, 0.0, 0.0, 2.0))
    with pytest.raises(VerificationError, match='finite'):
        CameraMounting(translation=(math.nan, 0.0, 0.0))
    # A rounded quaternion is renormalized.
    assert CameraMounting(rotation=(0.0, 0.0, 0.0, 1.0005)).rotation == (0.0, 0.0, 0.0, 1.0)
    with pytest.raises(ConfigError, match=r"camera_to_base_qx, camera_to_base_qy.*norm 0\.9 is not 1"):
        PipelineConfig(camera_to_base_qx=0.0, camera_to_base_qy=0.0, camera_to_base_qz=0.0, camera_to_base_qw=0.9)
    with pytest.raises(ConfigError, match='camera_to_base_qw: expected a finite number'):
        PipelineConfig(camera_to_base_qw=math.nan)
    with pytest.raises(ConfigError, match='camera_to_base_z: expected a value in'):
        PipelineConfig(camera_to_base_z=1e9)
    assert PipelineConfig().camera_to_base.is_default


def test_the_start_up_note_states_the_mounting() -> None:
    level, text = mounting_note(PipelineConfig())
    assert level == logging.INFO and 'default, a forward-looking camera at the base origin' in text
    moved = mounting_note(PipelineConfig(camera_to_base_x=0.5, camera_to_base_z=1.2))
    assert '(0.5, 0, 1.2) m' in moved[1]
