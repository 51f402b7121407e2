"""The relative pose of :func:`verify_matches` against synthetic two-camera scenes with a known answer.

Each scene (:mod:`fe_fusion_vpr_ros.testing.two_view_scenes`): 400 points at 5-40 m seen by
a query camera and a place camera turned by a yaw and moved sideways and forward, projected
with ``cv2.projectPoints`` and 0.5 px noise, seeded. The expected values are the scene's
ground truth. The grid is the one of issue 20: a turn plus a sideways offset is where the
pure rotation is biased (it absorbs the offset's parallax), so there the essential pose
must be the answer.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from fe_fusion_vpr_ros.testing.two_view_scenes import (
    CAMERA,
    TwoViewScene,
    add_outliers,
    direction_error_deg,
    rotation_error_deg,
    two_view_scene,
)
from fe_fusion_vpr_ros.verification import MIN_INLIERS, Verification, quaternion_to_rotation, verify_matches

YAWS_DEG = (0.0, 15.0, 30.0, 45.0)
LATERALS_M = (0.0, 0.5, 1.0, 2.0, 4.0)
FORWARDS_M = (0.0, 2.0, 4.0, 6.0)


def _verify(scene: TwoViewScene) -> Verification:
    return verify_matches(scene.query_points, scene.place_points, intrinsics=CAMERA, min_inliers=MIN_INLIERS)


def _rotation_error(result: Verification, scene: TwoViewScene) -> float:
    return rotation_error_deg(quaternion_to_rotation(result.rotation), scene.r_qp)


def test_the_essential_pose_is_kept_over_the_grid_and_a_pure_rotation_only_without_baseline() -> None:
    """Yaw 0-45 degrees x 0-4 m sideways x 0-6 m forward, 0.5 px noise: 80 cells, one seed each."""
    essential_errors, direction_errors = [], []
    for index, (yaw, lateral, forward) in enumerate(itertools.product(YAWS_DEG, LATERALS_M, FORWARDS_M)):
        scene = two_view_scene(yaw, lateral, forward, seed=index)
        result = _verify(scene)
        cell = (yaw, lateral, forward, result.method, result.inliers)
        assert result.verified, cell
        # 0.5 px noise against a 1 px threshold: nearly all of the 400 points are inliers.
        assert result.inliers >= 0.9 * len(scene.query_points), cell
        if lateral == 0 and forward == 0:
            # Zero baseline: no translation to observe; the pure rotation is exact.
            assert result.method == 'rotation' and result.translation is None, cell
            assert _rotation_error(result, scene) <= 0.2, cell
            continue
        # Any baseline of the grid (0.5 m or more) is parallax enough for the essential pose.
        assert result.method == 'essential', cell
        essential_errors.append(_rotation_error(result, scene))
        direction_errors.append(direction_error_deg(result.translation, scene))
        assert essential_errors[-1] <= 1.0, (cell, essential_errors[-1])
        assert direction_errors[-1] <= 5.0, (cell, direction_errors[-1])
        assert abs(np.linalg.norm(result.translation) - 1) < 1e-9
    assert len(essential_errors) == len(YAWS_DEG) * (len(LATERALS_M) * len(FORWARDS_M) - 1)
    # Typical errors are far below the bounds (measured: median 0.05 and 0.2 degrees).
    assert np.median(essential_errors) <= 0.2 and np.median(direction_errors) <= 0.5


def test_a_turn_with_a_sideways_offset_gives_the_essential_pose_not_the_biased_rotation() -> None:
    """Issue 20's case: yaw 20 degrees, 1 m right, 2 m forward, no noise (was: pure rotation 4.85 degrees off)."""
    scene = two_view_scene(20.0, 1.0, 2.0, noise_px=0.0, seed=1)
    result = _verify(scene)
    assert result.verified and result.method == 'essential', result
    assert _rotation_error(result, scene) <= 0.1
    assert abs(np.degrees(result.yaw_rad) - 20.0) <= 0.1
    assert result.translation is not None and direction_error_deg(result.translation, scene) <= 0.1


@pytest.mark.parametrize(('true_matches', 'outliers'), [(60, 400), (30, 470)])
def test_a_few_true_matches_among_many_outliers_are_found_every_time(true_matches: int, outliers: int) -> None:
    """60 true among 460 (issue 20: verified 2 of 10 times), and 30 among 500 (the threshold itself)."""
    for seed in range(10):
        scene = add_outliers(two_view_scene(20.0, 1.0, 2.0, points=true_matches, seed=seed), outliers,
                             seed=100 + seed)
        result = _verify(scene)
        assert result.verified and result.method == 'essential', (seed, result)
        # The true matches, plus the few uniform outliers that happen to lie within 1 px of
        # their epipolar line (measured: up to 9).
        assert true_matches - 3 <= result.inliers <= true_matches + 12, (seed, result.inliers)
        assert _rotation_error(result, scene) <= 1.0, seed


@pytest.mark.parametrize('pitch_deg', [2.0, 5.0])
def test_a_motion_off_the_ground_plane_among_outliers_is_found_by_the_refits(pitch_deg: float) -> None:
    """The planar seed is only a start: the general essential matrix refitted around it holds the pitch."""
    for seed in range(5):
        scene = add_outliers(two_view_scene(20.0, 1.0, 2.0, pitch_deg=pitch_deg, points=60, seed=seed), 400,
                             seed=100 + seed)
        result = _verify(scene)
        assert result.verified and result.method == 'essential', (seed, result)
        assert _rotation_error(result, scene) <= 1.0 and direction_error_deg(result.translation, scene) <= 5.0


def test_matches_without_a_common_geometry_are_not_verified() -> None:
    """A wrong place: 460 uniform matches. Chance inliers stay below the threshold (measured: at most 20)."""
    for seed in range(5):
        scene = add_outliers(two_view_scene(0.0, 0.0, 2.0, points=1, seed=seed), 459, seed=100 + seed)
        result = _verify(scene)
        assert not result.verified and result.inliers < MIN_INLIERS and result.reason, result
