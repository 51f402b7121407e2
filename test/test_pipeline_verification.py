"""Geometric verification inside LoopClosurePipeline: a slam map stores features, revisits verify.

A 60 m loop is driven twice by different traverses (seeds 1 and 2: other lateral offsets,
speeds and sensor noise), fed as the node's messages, then a loop of another world. Ground
truth is the simulator's pose of each frame (odometry positions and headings),
independent of the network and of verification: a candidate within 2 m of the query is a
true revisit, and a place of the first world retrieved for a frame of the other world is
a wrong place (in a 60 m loop every place is within 20 m of every other, and facades seen
from 10 m apart can truly overlap): the other world is localized against the saved map,
which also checks that the features survive saving. The acceptance rule under test is the
default ``min_inliers``.
"""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip('rclpy')
from test_pipeline_loop_closure import (  # the node's message path, shared with the pipeline tests
    LAP_OFFSET_NS,
    TINY_MODEL,
    drive,
    feed_image,
    image_msg,
)

from fe_fusion_vpr_ros.network import build_model, save_checkpoint
from fe_fusion_vpr_ros.pipeline import (
    Candidate,
    LoopClosurePipeline,
    PipelineConfig,
    PipelineError,
    estimate_pose,
)
from fe_fusion_vpr_ros.pipeline.localization import UNKNOWN_VARIANCE
from fe_fusion_vpr_ros.sim import CameraModel, SimulationConfig, TraverseSimulation
from fe_fusion_vpr_ros.verification import MIN_INLIERS, CameraIntrinsics, base_yaw
from msg_adapters import VERIFY_METHODS

SIM_CAMERA = CameraModel().intrinsics()
TRUE_M = 2.0
OTHER_WORLD_OFFSET_NS = 2 * LAP_OFFSET_NS
# A pipeline built here with torch_threads sets torch's threads, as the node's process wants.
pytestmark = pytest.mark.usefixtures('torch_threads_restored')


@pytest.fixture(scope='module')
def laps() -> tuple[list, list, list]:
    """Two traverses of world 3 and one of world 5."""
    config = SimulationConfig(frame_rate_hz=5.0)
    return tuple(list(TraverseSimulation(world, 'daytime', seed, route_length=60.0, config=config))
                 for world, seed in ((3, 1), (3, 2), (5, 1)))


@pytest.fixture(scope='module')
def checkpoint(tmp_path_factory: pytest.TempPathFactory):
    path = tmp_path_factory.mktemp('verification') / 'tiny.pt'
    save_checkpoint(path, build_model(TINY_MODEL, seed=0))
    return path


def _pipeline(checkpoint, **settings: object) -> LoopClosurePipeline:
    # Single-keyframe candidates: these tests judge verification on the places the search returns.
    # (Ranked by sequences, the other-world lap brings other wrong places, two of which pass with
    # 30 and 38 inliers at min_inliers 30: verification's own weakness, not the ranking's.)
    values = {'checkpoint': str(checkpoint), 'optimization': 'eager', 'torch_threads': 1, 'exclude_recent_s': 20.0,
              'max_pose_gap_s': 0.2, 'keyframe_interval_s': 1.0, 'min_travel_m': 1.0, 'k': 3, 'sequence_length': 1,
              **settings}
    return LoopClosurePipeline(PipelineConfig(**values), live_poses=True)


def _drive(pipeline: LoopClosurePipeline, frames: list, offset_ns: int = 0) -> list:
    return drive(pipeline, frames, offset_ns, headings=True)


def _yaw(q) -> float:
    return 2.0 * math.atan2(q[2], q[3])


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


@pytest.mark.slow
def test_revisits_verify_with_the_true_heading_change_and_wrong_places_are_never_consistent(
        laps, checkpoint, tmp_path) -> None:
    pipeline = _pipeline(checkpoint)
    pipeline.set_intrinsics(CameraIntrinsics.from_manifest({'camera': SIM_CAMERA}))
    assert pipeline.intrinsics_source == 'camera_info'
    first = _drive(pipeline, laps[0])
    assert pipeline.database.places_with_features == len(pipeline.database) == len(first)
    second = _drive(pipeline, laps[1], offset_ns=LAP_OFFSET_NS)
    true = []
    for keyframe, result in second:
        assert result.verification_ran
        true += [(keyframe, c) for c in result.candidates
                 if np.linalg.norm(np.subtract(c.position[:2], keyframe.position[:2])) < TRUE_M]
    pipeline.save_map(str(tmp_path / 'map'))
    localize = _pipeline(checkpoint, map_mode='localize', map_path=str(tmp_path / 'map'))
    localize.set_intrinsics(CameraIntrinsics.from_manifest({'camera': SIM_CAMERA}))
    assert localize.database.places_with_features == len(pipeline.database)
    other_world = _drive(localize, laps[2], offset_ns=OTHER_WORLD_OFFSET_NS)
    wrong = [c for _, result in other_world for c in result.candidates]
    assert len(true) >= 10 and len(wrong) >= 10, (len(true), len(wrong))
    # A wrong place may reach min_inliers by chance; the keyframes around it never match its neighbours.
    assert not any(c.consistent for c in wrong), [(c.inliers, c.verify_method) for c in wrong if c.consistent]
    assert sum(c.consistent for _, c in true) >= 0.5 * len(true), [c.inliers for _, c in true]
    # Single frames are not enough evidence: a few wrong places pass min_inliers by chance
    # (the consistency check above is what keeps them out of a pose graph).
    chance = [c for c in wrong if c.verified]
    assert len(chance) <= 0.1 * len(wrong), ([c.inliers for c in chance], len(wrong))
    assert all(c.verify_method == 'failed' for c in wrong if not c.verified)
    verified = [(k, c) for k, c in true if c.verified]
    # Each edge says what it is: the model, the features matched, how many matches; a
    # rotation-only edge carries no translation, an essential one does.
    for _, candidate in true:
        assert candidate.verify_method in (('essential', 'rotation') if candidate.verified else ('failed',))
        assert candidate.modality == 'intensity' and candidate.matches >= candidate.inliers
        assert (candidate.translation is not None) == (candidate.verify_method == 'essential')
        # A covariance per verified pose; a rotation-only one knows nothing of the translation.
        assert (candidate.variances is not None) == candidate.verified
        if candidate.verify_method == 'rotation':
            assert candidate.variances[:3] == (UNKNOWN_VARIANCE,) * 3
    rows = np.concatenate([result.candidate_rows() for _, result in second])
    assert rows['verify_method'].tolist() == [VERIFY_METHODS.index(c.verify_method)
                                              for _, result in second for c in result.candidates]
    assert (rows['verified'] == (rows['verify_method'] >= VERIFY_METHODS.index('essential'))).all()
    assert len(verified) >= 0.8 * len(true), [c.inliers for _, c in true]
    # The simulator renders in the route frame (its corners are not seen as turns), so the
    # true heading change is the place camera's yaw to the route minus the query's.
    place_yaw = {frame.stamp_ns: frame.yaw for frame in laps[0]}
    query_yaw = {frame.stamp_ns + LAP_OFFSET_NS: frame.yaw for frame in laps[1]}
    errors = []
    for keyframe, candidate in verified:
        assert candidate.inliers >= MIN_INLIERS and candidate.rotation is not None
        truth = _wrap(place_yaw[candidate.stamp_ns] - query_yaw[keyframe.stamp_ns])
        measured = -_wrap(2.0 * math.atan2(candidate.rotation[1], candidate.rotation[3]))
        errors.append(math.degrees(abs(_wrap(measured - truth))))
        # The default camera_to_base (a forward-looking camera) turns that heading change into the
        # same yaw about the base's z axis.
        assert abs(_wrap(base_yaw(candidate.base_rotation) - measured)) < math.radians(0.01)
    # Most edges are within a degree; a few short-baseline ones are off by several (here one
    # essential pose of 94 inliers, 5.5 degrees; bench_verification's sunset maximum is 6.6).
    assert np.median(errors) < 1.5 and np.mean(np.array(errors) < 3.0) >= 0.8 and max(errors) < 8.0, errors
    stats = pipeline.stats
    everything = first + second
    assert stats.verified_candidates + stats.unverified_candidates == sum(len(r.candidates) for _, r in everything)
    assert stats.verified_candidates == sum(c.verified for _, r in everything for c in r.candidates)


@pytest.mark.slow
def test_drop_keeps_only_verified_candidates_and_verify_off_stores_no_features(laps, checkpoint) -> None:
    dropping = _pipeline(checkpoint, verify_failed='drop')
    _drive(dropping, laps[0])
    second = _drive(dropping, laps[1], offset_ns=LAP_OFFSET_NS)
    published = [c for _, result in second for c in result.candidates]
    assert published and all(c.verified for c in published)
    assert dropping.intrinsics_source == 'none'  # fundamental/homography: inliers, no rotation
    assert all(c.rotation is None and c.inliers >= MIN_INLIERS for c in published)
    assert all(c.verify_method in ('fundamental', 'homography') for c in published)
    assert dropping.stats.unverified_candidates > 0

    plain = _pipeline(checkpoint, verify=False)
    results = _drive(plain, laps[0][:40])
    assert plain.database.places_with_features == 0
    assert all(not r.verification_ran and not any(c.verified for c in r.candidates) for _, r in results)
    assert all(c.verify_method == 'not_run' and c.matches == 0 for _, r in results for c in r.candidates)
    plain.reconfigure(verify=True, min_inliers=40, verify_failed='drop')  # dynamic settings
    with pytest.raises(Exception, match='verify_failed'):
        plain.reconfigure(verify_failed='discard')


def test_intrinsics_come_from_the_settings_first_and_are_scaled_to_the_keyframes(checkpoint) -> None:
    pipeline = _pipeline(checkpoint, camera_fx=200.0)
    intrinsics = pipeline.intrinsics_for(346, 260)
    assert (intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy) == (200.0, 200.0, 172.5, 129.5)
    pipeline.set_intrinsics(CameraIntrinsics(fx=400.0, fy=400.0, cx=345.5, cy=259.5, width=692, height=520))
    assert pipeline.intrinsics_source == 'settings'
    camera_info = _pipeline(checkpoint)
    camera_info.set_intrinsics(CameraIntrinsics(fx=400.0, fy=400.0, cx=345.5, cy=259.5, width=692, height=520))
    half = camera_info.intrinsics_for(346, 260)  # binned by 2: pixel centres scale, (345.5 + 0.5) / 2 - 0.5
    assert (half.fx, half.cx, half.cy, half.width) == (200.0, 172.5, 129.5, 346)
    with pytest.raises(PipelineError, match='CameraIntrinsics or None'):
        camera_info.set_intrinsics({'fx': 1.0})


@pytest.mark.slow
def test_the_camera_size_from_camera_info_rejects_other_images_at_once(laps, checkpoint) -> None:
    pipeline = _pipeline(checkpoint, keyframe_interval_s=0.2, min_travel_m=0.0)
    height, width = laps[0][0].image.shape
    assert pipeline.ingestion.set_camera_size(width, height) and not pipeline.ingestion.set_camera_size(width, height)
    assert pipeline.ingestion.sensor_size == (height, width)
    with pytest.raises(PipelineError, match=f'camera info declares {width}x{height}'):
        feed_image(pipeline, image_msg(np.zeros((height // 2, width // 2), np.uint8), 1), now_ns=0)
    # A new declared size is a real resolution change, followed at once.
    assert pipeline.ingestion.set_camera_size(width // 2, height // 2)
    assert pipeline.ingestion.sensor_size == (height // 2, width // 2) and pipeline.stats.resolution_changes == 1
    feed_image(pipeline, image_msg(np.zeros((height // 2, width // 2), np.uint8), 2), now_ns=0)
    with pytest.raises(PipelineError, match='expected positive sides'):
        pipeline.ingestion.set_camera_size(0, 10)


def _candidate(**fields: object) -> Candidate:
    values = {'place_id': 7, 'similarity': 0.9, 'stamp_ns': 5, 'position': (10.0, 20.0, 0.0),
              'orientation': None, 'verified': True, 'inliers': 120, 'rotation': None, **fields}
    return Candidate(**values)


def test_the_pose_comes_from_the_verified_match_with_most_inliers_with_a_documented_covariance() -> None:
    place_heading, turn = math.radians(30.0), math.radians(10.0)  # the place base turned 10 deg left
    base_rotation = (0.0, 0.0, math.sin(turn / 2), math.cos(turn / 2))  # about the base z (up) axis: left turn
    candidates = [_candidate(verified=False, inliers=10, place_id=1), _candidate(position=None, place_id=2),
                  _candidate(orientation=(0.0, 0.0, math.sin(place_heading / 2), math.cos(place_heading / 2)),
                             base_rotation=base_rotation)]
    estimate = estimate_pose(candidates, min_inliers=30, sigma_m=5.0, sigma_rad=0.1)
    assert estimate.place_id == 7 and estimate.position == (10.0, 20.0, 0.0) and estimate.orientation_known
    assert _yaw(estimate.orientation) == pytest.approx(place_heading - turn)
    covariance = np.array(estimate.covariance).reshape(6, 6)
    scale = 30 / 120  # variance scales with min_inliers / inliers
    np.testing.assert_allclose(np.diag(covariance), [25 * scale] * 3 + [0.01 * scale] * 3)
    assert np.count_nonzero(covariance - np.diag(np.diag(covariance))) == 0
    unknown = estimate_pose([_candidate(inliers=30)], min_inliers=30, sigma_m=5.0, sigma_rad=0.1)
    assert unknown.orientation == (0.0, 0.0, 0.0, 1.0) and not unknown.orientation_known
    np.testing.assert_allclose(np.diag(np.array(unknown.covariance).reshape(6, 6)), [25.0] * 3 + [UNKNOWN_VARIANCE] * 3)
    assert estimate_pose([_candidate(verified=False)], min_inliers=30, sigma_m=5.0, sigma_rad=0.1) is None
    # Of several verified places, the one sharing the most geometry (inliers) gives the pose; ties by rank.
    ranked = [_candidate(place_id=3, inliers=40), _candidate(place_id=4, inliers=90),
              _candidate(place_id=5, inliers=90)]
    assert estimate_pose(ranked, min_inliers=30, sigma_m=5.0, sigma_rad=0.1).place_id == 4


def test_the_pose_orientation_covariance_is_the_edge_variances_turned_into_the_map_axes() -> None:
    heading = math.radians(90.0)  # the query base faces the map's +y: its x axis is the map's y
    edge = (1.0, 1.0, 1.0, 0.04, 0.0001, 0.0009)  # var x, y, z, roll, pitch, yaw (base frame)
    candidate = _candidate(orientation=(0.0, 0.0, math.sin(heading / 2), math.cos(heading / 2)),
                           base_rotation=(0.0, 0.0, 0.0, 1.0), variances=edge)
    covariance = np.array(estimate_pose([candidate], min_inliers=30, sigma_m=5.0, sigma_rad=0.1).covariance)
    covariance = covariance.reshape(6, 6)
    # Roll (about the base x, the map's y) becomes rotation about the map's y; pitch about the map's x.
    np.testing.assert_allclose(np.diag(covariance)[3:], [0.0001, 0.04, 0.0009], atol=1e-12)
    np.testing.assert_allclose(covariance[:3, :3], np.eye(3) * 25 * 30 / 120)  # position: unchanged
    assert np.allclose(covariance, covariance.T) and np.count_nonzero(np.abs(covariance[:3, 3:]) > 0) == 0
    # Facing the map's diagonal, roll and pitch mix: an off-diagonal term of (roll - pitch) / 2.
    diagonal = math.radians(45.0)
    turned = estimate_pose([dataclasses.replace(candidate, orientation=(0.0, 0.0, math.sin(diagonal / 2),
                                                                        math.cos(diagonal / 2)))],
                           min_inliers=30, sigma_m=5.0, sigma_rad=0.1)
    block = np.array(turned.covariance).reshape(6, 6)[3:5, 3:5]
    np.testing.assert_allclose(block, [[0.02005, 0.01995], [0.01995, 0.02005]], atol=1e-9)


def test_camera_info_sets_the_size_and_the_intrinsics_once_and_an_uncalibrated_one_only_the_size(checkpoint) -> None:
    pipeline = _pipeline(checkpoint)
    calibrated = SimpleNamespace(width=692, height=520, binning_x=2, binning_y=2, distortion_model='plumb_bob', d=[],
                                 k=[400.0, 0.0, 345.5, 0.0, 400.0, 259.5, 0.0, 0.0, 1.0])
    assert pipeline.apply_camera_info(calibrated) == '346x260 images, fx 200.0 fy 200.0'
    assert pipeline.apply_camera_info(calibrated) == ''  # repeated with every image: nothing changes
    assert pipeline.ingestion.sensor_size == (260, 346) and pipeline.intrinsics_source == 'camera_info'
    uncalibrated = SimpleNamespace(width=640, height=480, binning_x=0, binning_y=0, distortion_model='',
                                   d=[], k=[0] * 9)
    assert 'no usable calibration' in pipeline.apply_camera_info(uncalibrated)
    assert pipeline.ingestion.sensor_size == (480, 640) and pipeline.intrinsics_source == 'none'
    with pytest.raises(PipelineError, match='integer width'):
        pipeline.apply_camera_info(SimpleNamespace(width='wide', height=480, k=[0] * 9))


def _camera_info(fx: float, **fields: object) -> SimpleNamespace:
    values = {'width': 346, 'height': 260, 'binning_x': 0, 'binning_y': 0, 'distortion_model': 'plumb_bob',
              'd': [0.0] * 5, 'k': [fx, 0.0, 172.5, 0.0, fx, 129.5, 0.0, 0.0, 1.0], **fields}
    return SimpleNamespace(**values)


@pytest.mark.parametrize(('info', 'reason'), [
    (_camera_info(0.0), 'focal lengths must be positive, got fx=0.0'),
    (_camera_info(-243.0), 'focal lengths must be positive, got fx=-243.0'),
    (_camera_info(math.nan), 'must be finite numbers, got fx=nan'),
    (_camera_info(math.inf), 'must be finite numbers, got fx=inf'),
    (_camera_info(243.0, distortion_model='kannala_brandt', d=[0.1, 0.01, 0.0, 0.0]),
     "distortion model 'kannala_brandt' is not supported"),
    (_camera_info(243.0, d=[0.1, 0.01, 0.0]), 'plumb_bob distortion needs 4 or 5 or 8 or 12 or 14 coefficients'),
])
def test_an_unusable_camera_info_is_reported_once_and_verification_runs_without_intrinsics_until_a_good_one(
        checkpoint, info: SimpleNamespace, reason: str) -> None:
    pipeline = _pipeline(checkpoint)
    line = pipeline.apply_camera_info(info)
    assert line.startswith('346x260 images, no usable calibration (') and reason in line
    assert line.endswith('verification falls back to a fundamental matrix or homography: inliers, no relative pose')
    assert reason in pipeline.intrinsics_problem and pipeline.intrinsics_source == 'none'
    assert pipeline.intrinsics_for(346, 260) is None  # verify_candidates' no-intrinsics path
    assert pipeline.ingestion.sensor_size == (260, 346)  # the image size still holds
    assert pipeline.apply_camera_info(info) == ''  # repeated with every image: reported once
    good = _camera_info(243.0)
    assert pipeline.apply_camera_info(good) == '346x260 images, fx 243.0 fy 243.0'  # a later good one is taken
    assert pipeline.intrinsics_problem == '' and pipeline.intrinsics_source == 'camera_info'
    assert pipeline.intrinsics_for(346, 260) == CameraIntrinsics(243.0, 243.0, 172.5, 129.5, 346, 260)
    # The latest CameraInfo is the one in effect: the same bad one again drops the calibration, silently
    # this time (already reported), and the problem is back for /diagnostics.
    assert pipeline.apply_camera_info(info) == ''
    assert reason in pipeline.intrinsics_problem and pipeline.intrinsics_for(346, 260) is None
    # The camera_fx.. settings win over any CameraInfo: nothing is wrong with verification then.
    settings = _pipeline(checkpoint, camera_fx=243.0)
    assert settings.apply_camera_info(info) and settings.intrinsics_problem == ''
    assert settings.intrinsics_source == 'settings'
