"""Geometric verification on simulated frames: revisits verify, wrong places do not, the pose is right.

Frames come from short scripted drives through the synthetic world (world 7, 300 m loop):
a daytime *map* drive (traverse seed 1, lane centre) at 12 places 25 m apart, and query
drives of other traverses past the same places, 1-1.5 m further along and up to 0.55 m
to the side (daytime traverse 2, night traverse 4). Ground truth is the simulator's pose
of each frame: a pair is a true revisit within 3 m and wrong beyond 50 m. The acceptance
threshold under test is the package's ``MIN_INLIERS``, chosen from the inlier counts
bench/bench_verification.py measured on whole traverses (wrong places > 50 m: p99 and
max below it); here the separation is checked on independent drives.
"""

from __future__ import annotations

import io
import itertools
import json
import math
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from fe_fusion_vpr_ros.errors import FeFusionVprError
from fe_fusion_vpr_ros.events import accumulate_counts
from fe_fusion_vpr_ros.sim import CameraModel, Trajectory, TraverseSimulation, load_world
from fe_fusion_vpr_ros.verification import (
    KEYPOINT_COLUMNS,
    MIN_INLIERS,
    CameraIntrinsics,
    FeatureConfig,
    FeatureFormatError,
    FeatureSet,
    IntrinsicsError,
    PlaceFeatures,
    VerificationError,
    event_image,
    extract_features,
    frame_quality,
    pack_features,
    rotation_to_quaternion,
    unpack_features,
    verify,
)

WORLD, ROUTE = 7, 300.0
PLACES_S = tuple(np.arange(10.0, ROUTE, 25.0))
TRUE_M, WRONG_M = 3.0, 50.0
INTRINSICS = CameraIntrinsics.from_manifest({'camera': CameraModel().intrinsics()})


def _drive(condition: str, s: float, seed: int, *, lateral: float = 1.75, yaw: float = 0.0):
    """The frame at arc length ``s`` of a 10 m/s drive, and its gray image and ON/OFF counts."""
    t = np.linspace(0.0, 0.08, 21)  # three frames at 25 Hz; the last one's events span (0.04, 0.08] s
    trajectory = Trajectory.from_samples(t, s - 0.8 + 10.0 * t, lateral, yaw)
    frame = list(TraverseSimulation(WORLD, condition, seed, route_length=ROUTE, trajectory=trajectory))[-1]
    counts = accumulate_counts(frame.events, width=frame.image.shape[1], height=frame.image.shape[0])
    return frame, frame.image.astype(np.float32) / 255.0, counts


def _features(condition: str, s: float, seed: int, **pose: float):
    frame, gray, counts = _drive(condition, s, seed, **pose)
    return frame, extract_features(gray, counts)


@pytest.fixture(scope='module')
def day_map() -> list:
    return [_features('daytime', s, 1) for s in PLACES_S]


@pytest.fixture(scope='module')
def day_queries() -> list:
    return [_features('daytime', s + 1.5, 2, lateral=1.2, yaw=0.02) for s in PLACES_S]


@pytest.fixture(scope='module')
def night_queries() -> list:
    return [_features('night', s + 1.0, 4, lateral=1.5) for s in PLACES_S]


def _pairs(queries: list, places: list) -> tuple[list, list]:
    """(verification, inliers counted with min_inliers=5) of true revisits (<= 3 m) and of wrong places (> 50 m).

    The verification uses ``MIN_INLIERS``; the loose count shows the whole distribution
    (a strict run skips RANSAC when there are fewer matches than the threshold).
    """
    true, wrong = [], []
    for (fq, q), (fp, p) in itertools.product(queries, places):
        distance = math.hypot(fq.x - fp.x, fq.y - fp.y)
        if TRUE_M < distance <= WRONG_M:
            continue
        row = (verify(q, p, intrinsics=INTRINSICS, min_inliers=MIN_INLIERS),
               verify(q, p, intrinsics=INTRINSICS, min_inliers=5).inliers)
        (true if distance <= TRUE_M else wrong).append(row)
    return true, wrong


# ------------------------------------------------------------------ accept / reject
def test_daytime_revisits_verify_and_places_far_apart_do_not(day_map: list, day_queries: list) -> None:
    true, wrong = _pairs(day_queries, day_map)
    assert len(true) == len(PLACES_S) and len(wrong) > 5 * len(PLACES_S)
    true_inliers = sorted(count for _, count in true)
    wrong_inliers = sorted(count for _, count in wrong)
    assert all(v.verified and v.method in ('essential', 'rotation') and v.modality == 'intensity' and not v.reason
               for v, _ in true), true_inliers
    # The query drive is turned by 0.02 rad: every true pair's rotation says so (within 2 degrees).
    assert all(abs(math.degrees(v.yaw_rad + 0.02)) < 2.0 for v, _ in true), [v.yaw_rad for v, _ in true]
    assert not any(v.verified for v, _ in wrong) and all(v.reason for v, _ in wrong), wrong_inliers[-5:]
    # Separated distributions (measured: true 104-177, wrong at most 19), the threshold in
    # the gap with room on both sides.
    assert true_inliers[0] >= 2 * MIN_INLIERS, true_inliers
    assert wrong_inliers[-1] < MIN_INLIERS, wrong_inliers[-5:]


def test_night_queries_use_event_features_and_never_accept_a_wrong_place(day_map: list,
                                                                        night_queries: list) -> None:
    assert all(q.intensity_dark and len(q.intensity) == 0 and len(q.events) > 100 for _, q in night_queries)
    true, wrong = _pairs(night_queries, day_map)
    assert all(v.modality == 'events' for v, _ in true + wrong)
    true_inliers = sorted(count for _, count in true)
    wrong_inliers = sorted(count for _, count in wrong)
    assert not any(v.verified for v, _ in wrong), wrong_inliers[-5:]
    # Events across day and night match less well than frames by day (measured here: 5-53
    # inliers for true pairs, at most 16 for wrong ones): the typical true pair still beats
    # every wrong one, and the best ones pass the threshold.
    assert np.median(true_inliers) > wrong_inliers[-1], (true_inliers, wrong_inliers[-3:])
    assert any(v.verified for v, _ in true), true_inliers


def test_without_intrinsics_the_fundamental_fallback_counts_inliers_but_gives_no_pose(
        day_map: list, day_queries: list) -> None:
    (_, query), (_, place), (_, far) = day_queries[2], day_map[2], day_map[7]
    same = verify(query, place, intrinsics=None, min_inliers=MIN_INLIERS)
    assert same.verified and same.method == 'fundamental' and same.inliers >= 2 * MIN_INLIERS
    assert same.rotation is None and same.translation is None and math.isnan(same.yaw_rad)
    other = verify(query, far, intrinsics=None, min_inliers=MIN_INLIERS)
    assert not other.verified and other.inliers < MIN_INLIERS and other.reason


# ------------------------------------------------------------------ relative pose
def _straight(world, s: float, length: float = 20.0) -> bool:
    _, _, heading = world.route_pose(np.arange(s - length, s + length, 0.5))
    return float(np.ptp(np.unwrap(heading))) < 1e-6


@pytest.mark.parametrize('yaw_deg', [-15.0, -6.0, 4.0, 12.0])
def test_relative_rotation_matches_the_true_heading_change(yaw_deg: float) -> None:
    """Place camera 2 m ahead of the query, query turned by ``yaw_deg``: rotation within 1.5 degrees."""
    world, _ = load_world(WORLD, ROUTE)
    s = 30.0
    assert _straight(world, s)  # the renderer's corridor is straight here, so heading = route heading + yaw
    fp, place = _features('daytime', s, 1)
    fq, query = _features('daytime', s - 2.0, 2, yaw=math.radians(yaw_deg))
    result = verify(query, place, intrinsics=INTRINSICS, min_inliers=MIN_INLIERS)
    assert result.verified, result.reason
    true_change = math.degrees(fp.heading - fq.heading)  # place minus query, counter-clockwise positive
    assert abs(true_change + yaw_deg) < 1e-6
    assert abs(math.degrees(result.yaw_rad) - true_change) < 1.5, (math.degrees(result.yaw_rad), true_change)
    # A pure heading change is a rotation about the camera's vertical (optical y) axis.
    x, y, z, w = result.rotation
    assert abs(x) < 0.01 and abs(z) < 0.01 and abs(2 * math.degrees(math.atan2(-y, w)) - true_change) < 1.5
    # The place is 2 m ahead along the route, which the query camera sees turned by -yaw
    # (x right, z forward): the direction (sin yaw, 0, cos yaw).
    expected = np.array([math.sin(math.radians(yaw_deg)), 0.0, math.cos(math.radians(yaw_deg))])
    angle = math.degrees(math.acos(float(np.clip(np.dot(result.translation, expected), -1, 1))))
    assert angle < 10.0, (result.translation, expected)


def test_translation_direction_points_from_the_query_to_the_place_camera() -> None:
    _, place = _features('daytime', 100.0, 1)
    _, behind = _features('daytime', 97.0, 2)  # the place is 3 m ahead: +z
    _, right = _features('daytime', 100.0, 2, lateral=0.75)  # query 1 m right of the place: place at -x
    ahead = verify(behind, place, intrinsics=INTRINSICS, min_inliers=MIN_INLIERS)
    left = verify(right, place, intrinsics=INTRINSICS, min_inliers=MIN_INLIERS)
    assert ahead.verified and left.verified
    assert ahead.translation[2] > 0.95, ahead.translation
    assert left.translation[0] < -0.9, left.translation
    for result in (ahead, left):
        assert abs(np.linalg.norm(result.translation) - 1) < 1e-9
        # No heading change; a sideways baseline trades a little rotation for translation
        # (the bas-relief ambiguity): measured 1.05 degrees for the 1 m step.
        assert abs(math.degrees(result.yaw_rad)) < 1.5


@pytest.mark.parametrize('s', [100.0, 175.0])
def test_the_same_pose_seen_again_gives_its_rotation_and_no_translation(s: float) -> None:
    """Zero baseline: the essential decomposition alone turned s=175 into a 162 degree turn."""
    _, place = _features('daytime', s, 1)
    _, query = _features('daytime', s, 2)  # same pose, another traverse (its own sensor noise)
    result = verify(query, place, intrinsics=INTRINSICS, min_inliers=MIN_INLIERS)
    assert result.verified and result.method == 'rotation' and result.translation is None
    assert abs(math.degrees(result.yaw_rad)) < 0.5
    assert 2 * math.degrees(math.acos(min(abs(result.rotation[3]), 1.0))) < 0.5  # total rotation angle


def test_rotation_to_quaternion_matches_rodrigues() -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = rng.uniform(0, math.pi)
        matrix, _ = cv2.Rodrigues(axis * angle)
        x, y, z, w = rotation_to_quaternion(matrix)
        assert w >= 0 and abs(x * x + y * y + z * z + w * w - 1) < 1e-9
        expected = np.r_[axis * math.sin(angle / 2), math.cos(angle / 2)]
        assert np.allclose((x, y, z, w), expected, atol=1e-7) or np.allclose((x, y, z, w), -expected, atol=1e-7)


# ------------------------------------------------------------------ the intensity rule
def test_dark_or_flat_frames_use_event_features_and_bright_textured_ones_do_not(day_map: list) -> None:
    _, gray, counts = _drive('daytime', 60.0, 1)
    bright = extract_features(gray, counts)
    assert frame_quality(gray).usable and not bright.intensity_dark and len(bright.intensity) > 300
    assert len(bright.events) > 100  # the default policy keeps events too: a day map must serve night queries
    dark = gray * 0.05  # under-exposed: mean below 0.08 of full scale
    assert frame_quality(dark).brightness < 0.08 and not frame_quality(dark).usable
    flat = np.full_like(gray, 0.5)
    assert not frame_quality(flat).usable
    for frame in (dark, flat):
        features = extract_features(frame, counts)
        assert features.intensity_dark and len(features.intensity) == 0 and len(features.events) > 100
    only_dark = FeatureConfig(event_features='dark')
    assert len(extract_features(gray, counts, config=only_dark).events) == 0
    assert len(extract_features(dark, counts, config=only_dark).events) > 100
    _, night_gray, _ = _drive('night', 60.0, 4)
    quality = frame_quality(night_gray)
    # Night: auto-exposure keeps the mean up, but the texture is within 2.75 noise sigmas.
    assert quality.brightness > 0.2 and quality.texture_snr < 2.75 and not quality.usable


def test_a_stationary_camera_sees_only_noise_events_and_gets_no_event_features() -> None:
    t = np.linspace(0.0, 0.08, 21)
    frame = list(TraverseSimulation(WORLD, 'daytime', 1, route_length=ROUTE,
                                    trajectory=Trajectory.from_samples(t, np.full_like(t, 60.0))))[-1]
    counts = accumulate_counts(frame.events, width=346, height=260)
    image, signal = event_image(counts)
    assert counts.sum() > 0 and signal < 300 and image.dtype == np.uint8
    features = extract_features(frame.image.astype(np.float32) / 255.0, counts)
    assert len(features.events) == 0 and len(features.intensity) > 0


def test_max_features_bounds_each_modality() -> None:
    _, gray, counts = _drive('daytime', 60.0, 1)
    features = extract_features(gray, counts, max_features=50)
    assert 0 < len(features.intensity) <= 50 and 0 < len(features.events) <= 50


# ------------------------------------------------------------------ storage arrays
def _assert_same(a: PlaceFeatures, b: PlaceFeatures) -> None:
    assert (a.width, a.height, a.intensity_dark) == (b.width, b.height, b.intensity_dark)
    for name in ('intensity', 'events'):
        assert np.array_equal(getattr(a, name).keypoints, getattr(b, name).keypoints)
        assert np.array_equal(getattr(a, name).descriptors, getattr(b, name).descriptors)


def test_to_arrays_from_arrays_round_trip_through_an_npz(day_map: list, night_queries: list) -> None:
    for _, features in (day_map[0], night_queries[0]):
        arrays = features.to_arrays()
        assert all(isinstance(v, np.ndarray) and v.dtype != object for v in arrays.values())
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)
        buffer.seek(0)
        with np.load(buffer, allow_pickle=False) as loaded:
            back = PlaceFeatures.from_arrays(loaded)
        _assert_same(features, back)
        assert features.nbytes == sum(v.nbytes for v in arrays.values())
    keypoints = day_map[0][1].intensity.keypoints
    assert keypoints.shape[1] == len(KEYPOINT_COLUMNS) and np.all(keypoints[:, 2] > 0)  # size column


def test_pack_unpack_round_trip_keeps_every_place_and_the_gaps(day_map: list, night_queries: list,
                                                               tmp_path: Path) -> None:
    places = [day_map[0][1], None, night_queries[1][1], PlaceFeatures(width=346, height=260), day_map[3][1]]
    path = tmp_path / 'features.npz'
    np.savez(path, **pack_features(places))
    with np.load(path, allow_pickle=False) as loaded:
        back = unpack_features(loaded, count=len(places))
    assert back[1] is None and back[3].empty
    for original, restored in zip(places, back, strict=True):
        if original is not None:
            _assert_same(original, restored)
    assert unpack_features(pack_features([])) == []
    with np.load(path, allow_pickle=False) as loaded:
        with pytest.raises(FeatureFormatError, match='5 places stored, the map holds 4'):
            unpack_features(loaded, count=4)


def test_broken_feature_arrays_are_refused_with_the_reason(day_map: list) -> None:
    features = day_map[0][1]
    arrays = features.to_arrays()
    with pytest.raises(FeatureFormatError, match='lack event_descriptors'):
        PlaceFeatures.from_arrays({k: v for k, v in arrays.items() if k != 'event_descriptors'})
    with pytest.raises(FeatureFormatError, match='keypoints but'):
        PlaceFeatures.from_arrays(arrays | {'intensity_descriptors': arrays['intensity_descriptors'][:-1]})
    with pytest.raises(FeatureFormatError, match='uint8'):
        PlaceFeatures.from_arrays(arrays | {'intensity_descriptors': arrays['intensity_descriptors'].astype(np.int16)})
    with pytest.raises(FeatureFormatError, match='outside the 100x100 image'):
        PlaceFeatures.from_arrays(arrays | {'size': np.array([100, 100], np.int32)})
    packed = pack_features([features, features])
    broken = packed | {'intensity_offsets': packed['intensity_offsets'][::-1].copy()}
    with pytest.raises(FeatureFormatError, match='intensity offsets'):
        unpack_features(broken)
    with pytest.raises(FeatureFormatError, match='format_version'):
        unpack_features(packed | {'format_version': np.array([99], np.int32)})
    with pytest.raises(FeatureFormatError, match="'sizes' is missing"):
        unpack_features({k: v for k, v in packed.items() if k != 'sizes'})
    with pytest.raises(FeatureFormatError, match='float32'):
        FeatureSet(np.zeros((3, 4), np.float32), np.zeros((3, 32), np.uint8))


# ------------------------------------------------------------------ bad inputs
def test_bad_frames_and_counts_raise_clear_errors() -> None:
    gray = np.full((260, 346), 0.5, np.float32)
    counts = np.zeros((2, 260, 346), np.int32)
    cases = [
        (np.zeros((0, 0), np.float32), counts, 'both sides >= 64'),
        (np.zeros((2, 260, 346), np.float32), counts, r'\(H, W\)'),
        (np.where(np.eye(260, 346) > 0, np.nan, gray).astype(np.float32), counts, 'NaN'),
        (gray.astype(np.int64), counts, 'float in \\[0, 1\\] or uint8'),
        (gray, np.zeros((260, 346), np.int32), r'\(2, 260, 346\)'),
        (gray, np.zeros((2, 100, 346), np.int32), r'\(2, 260, 346\)'),
        (gray, -np.ones((2, 260, 346), np.int32), 'non-negative'),
        ([[0.5] * 346] * 260, counts, 'numpy array'),
    ]
    for frame, events, message in cases:
        with pytest.raises(VerificationError, match=message):
            extract_features(frame, events)
    with pytest.raises(VerificationError, match='max_features'):
        extract_features(gray, counts, max_features=0)
    with pytest.raises(VerificationError, match='event_features'):
        FeatureConfig(event_features='sometimes')
    assert issubclass(VerificationError, FeFusionVprError) and issubclass(FeatureFormatError, VerificationError)
    empty = extract_features(gray, None)  # no events, no texture: nothing, and that is not an error
    assert empty.empty and empty.intensity_dark


def test_verify_rejects_bad_arguments_and_reports_empty_features(day_map: list) -> None:
    features = day_map[0][1]
    empty = PlaceFeatures(width=346, height=260)
    with pytest.raises(VerificationError, match='must be PlaceFeatures'):
        verify(features.to_arrays(), features, intrinsics=INTRINSICS, min_inliers=MIN_INLIERS)
    with pytest.raises(VerificationError, match='min_inliers'):
        verify(features, features, intrinsics=INTRINSICS, min_inliers=4)
    with pytest.raises(IntrinsicsError, match=r'for 640x480 images but the features come from 346x260'):
        verify(features, features, intrinsics=INTRINSICS.scaled(640, 480), min_inliers=MIN_INLIERS)
    with pytest.raises(VerificationError, match='ratio'):
        verify(features, features, intrinsics=INTRINSICS, min_inliers=MIN_INLIERS, ratio=1.5)
    for query, place, message in ((empty, features, 'query has no features'),
                                  (features, empty, 'place has no features'),
                                  (features, PlaceFeatures(width=640, height=480), 'image sizes differ')):
        result = verify(query, place, intrinsics=None, min_inliers=MIN_INLIERS)
        assert not result.verified and message in result.reason and result.rotation is None
    events_only = PlaceFeatures(width=346, height=260, events=features.events, intensity_dark=True)
    intensity_only = PlaceFeatures(width=346, height=260, intensity=features.intensity)
    result = verify(events_only, intensity_only, intrinsics=INTRINSICS, min_inliers=MIN_INLIERS)
    assert not result.verified and 'no modality in common' in result.reason
    same = verify(features, features, intrinsics=INTRINSICS, min_inliers=MIN_INLIERS)
    assert same.verified and same.inliers > 0.9 * len(features.intensity)
    # No parallax: the essential matrix is degenerate, a pure rotation (the identity) is the pose.
    assert same.method == 'rotation' and same.translation is None
    assert np.allclose(same.rotation, (0.0, 0.0, 0.0, 1.0), atol=1e-6)


# ------------------------------------------------------------------ intrinsics
def test_intrinsics_from_camera_info_and_from_the_simulator_manifest(tmp_path: Path) -> None:
    camera = CameraModel()
    info = SimpleNamespace(k=[243.0, 0.0, 172.5, 0.0, 243.0, 129.5, 0.0, 0.0, 1.0], width=346, height=260,
                           d=[0.0] * 5, distortion_model='plumb_bob', binning_x=0, binning_y=0)
    from_info = CameraIntrinsics.from_camera_info(info)
    assert (from_info.fx, from_info.fy, from_info.cx, from_info.cy) == (243.0, 243.0, 172.5, 129.5)
    assert np.array_equal(from_info.matrix, np.array([[243.0, 0, 172.5], [0, 243.0, 129.5], [0, 0, 1]]))
    ros1 = CameraIntrinsics.from_camera_info({'K': info.k, 'width': 346, 'height': 260, 'D': []})
    assert ros1 == from_info
    binned = CameraIntrinsics.from_camera_info(SimpleNamespace(**{**vars(info), 'binning_x': 2, 'binning_y': 2}))
    assert (binned.width, binned.height, binned.fx, binned.cx) == (173, 130, 121.5, 86.0)
    manifest = {'camera': {**camera.intrinsics(), 'frame_id': 'dvs', 'mount_height_m': 1.4}, 'world_seed': 7}
    path = tmp_path / 'world7_daytime_t1.manifest.json'
    path.write_text(json.dumps(manifest), encoding='utf-8')
    for source in (manifest, manifest['camera'], path, str(path)):
        assert CameraIntrinsics.from_manifest(source) == from_info
    uncalibrated = SimpleNamespace(k=[0.0] * 9, width=346, height=260)
    with pytest.raises(IntrinsicsError, match='focal lengths must be positive'):
        CameraIntrinsics.from_camera_info(uncalibrated)
    with pytest.raises(IntrinsicsError, match='k must hold 9 numbers'):
        CameraIntrinsics.from_camera_info(SimpleNamespace(k=[1.0, 2.0], width=346, height=260))
    with pytest.raises(IntrinsicsError, match='lacks cy'):
        CameraIntrinsics.from_manifest({'camera': {'fx': 1, 'fy': 1, 'cx': 1, 'width': 2, 'height': 2}})
    with pytest.raises(IntrinsicsError, match='cannot read'):
        CameraIntrinsics.from_manifest(tmp_path / 'missing.json')
    with pytest.raises(IntrinsicsError, match='not supported'):
        CameraIntrinsics(243.0, 243.0, 172.5, 129.5, 346, 260, distortion=(0.1,), distortion_model='unknown')
    # Coefficient counts OpenCV cannot undistort with are refused once, not at every query.
    with pytest.raises(IntrinsicsError, match='plumb_bob distortion needs 4 or 5 or 8 or 12 or 14 coefficients, got 3'):
        CameraIntrinsics(243.0, 243.0, 172.5, 129.5, 346, 260, distortion=(0.1, 0.0, 0.0))
    with pytest.raises(IntrinsicsError, match='equidistant distortion needs 4 coefficients, got 5'):
        CameraIntrinsics(243.0, 243.0, 172.5, 129.5, 346, 260, distortion=(0.1,) * 5, distortion_model='equidistant')


def test_distorted_keypoints_are_undistorted_to_the_ideal_pinhole() -> None:
    coefficients = (-0.3, 0.1, 0.001, -0.001, 0.0)
    camera = CameraIntrinsics(243.0, 243.0, 172.5, 129.5, 346, 260, distortion=coefficients)
    rng = np.random.default_rng(1)
    ideal = np.c_[rng.uniform(20, 326, 40), rng.uniform(20, 240, 40)]
    rays = np.c_[(ideal - [172.5, 129.5]) / 243.0, np.ones(40)]
    distorted, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), camera.matrix, np.asarray(coefficients))
    assert np.abs(camera.undistort(distorted.reshape(-1, 2).astype(np.float32)) - ideal).max() < 0.05
    assert camera.undistort(ideal.astype(np.float32)) is not None
    pinhole = CameraIntrinsics(243.0, 243.0, 172.5, 129.5, 346, 260)
    points = ideal.astype(np.float32)
    assert pinhole.undistort(points) is points


def test_descriptor_matching_equals_opencv_knn_with_the_ratio_test_and_one_to_one() -> None:
    from fe_fusion_vpr_ros.verification.features import FeatureSet
    from fe_fusion_vpr_ros.verification.geometry import _match

    rng = np.random.default_rng(11)
    place_descriptors = rng.integers(0, 256, (400, 32), dtype=np.uint8)
    # Queries: noisy copies of place descriptors (true matches), exact duplicates (ties of the two
    # nearest when a place descriptor is repeated) and random ones.
    place_descriptors[50:60] = place_descriptors[40:50]
    flips = rng.random((300, 256)) < 0.05
    noisy = np.packbits(np.unpackbits(place_descriptors[:300], axis=1) ^ flips, axis=1)
    query_descriptors = np.concatenate([noisy, place_descriptors[40:60], rng.integers(0, 256, (80, 32), np.uint8)])

    def features(descriptors: np.ndarray) -> FeatureSet:
        keypoints = np.zeros((len(descriptors), 6), np.float32)
        keypoints[:, 0] = np.arange(len(descriptors))  # x = row, so points say which descriptor matched
        return FeatureSet(keypoints, descriptors)

    query_points, place_points = _match(features(query_descriptors), features(place_descriptors), 0.8)
    expected = {}
    for pair in cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(query_descriptors, place_descriptors, k=2):
        best, second = pair
        if best.distance < 0.8 * second.distance:
            kept = expected.get(best.trainIdx)
            if kept is None or best.distance < kept[1]:
                expected[best.trainIdx] = (best.queryIdx, best.distance)
    got = sorted(zip(query_points[:, 0].astype(int).tolist(), place_points[:, 0].astype(int).tolist(), strict=True))
    assert got == sorted((query, place) for place, (query, _) in expected.items())
    assert len(got) > 250  # the noisy copies match; duplicates and random ones do not
