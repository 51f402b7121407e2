"""vpr_node in localize mode over real DDS: CameraInfo in, verified candidates, ~/pose and markers out.

A map of one traverse of a 60 m loop is built offline by the pipeline (with verification
features) and saved; the node localizes a second traverse (another seed: other lateral
offsets and noise) against it, with the simulated camera's CameraInfo published beside the
images. Ground truth is the simulator's position of each query frame, independent of the
node: the published pose must lie within the place spacing of it, its covariance must be
the documented one, and the markers must join the query's odometry position to the
verified places.
"""

from __future__ import annotations

import importlib.util
import math
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseWithCovarianceStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image, PointCloud2  # noqa: E402
from test_pipeline_loop_closure import TINY_MODEL, events_msg, image_msg, odometry_msg  # noqa: E402
from test_pipeline_verification import _drive, _pipeline  # noqa: E402
from test_vpr_node_dds import NodeProcess, _spin  # noqa: E402
from test_vpr_node_robustness_dds import _dds_client, _node, _spin_until  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from fe_fusion_vpr_ros.network import build_model, save_checkpoint  # noqa: E402
from fe_fusion_vpr_ros.sim import CameraModel, SimulationConfig, TraverseSimulation  # noqa: E402
from fe_fusion_vpr_ros.verification import (  # noqa: E402
    MIN_INLIERS,
    UNKNOWN_VARIANCE,
    base_yaw,
    edge_variances,
    relative_yaw,
)
from msg_adapters import (  # noqa: E402
    VARIANCE_FIELDS,
    VERIFY_METHODS,
    VERIFY_MODALITIES,
    decode_candidate_pointcloud,
)

# The offline map is built by a pipeline in this process, whose torch_threads sets torch's threads.
pytestmark = pytest.mark.usefixtures('torch_threads_restored')
QUERY_OFFSET_NS = 60_000_000_000
_NS = 1_000_000_000
REPO = Path(__file__).resolve().parents[1]


def _camera_info(stamp_ns: int, *, focal: float | None = None) -> CameraInfo:
    """The simulated camera's CameraInfo; ``focal`` replaces both focal lengths (0: an uncalibrated camera)."""
    camera = CameraModel().intrinsics()
    fx, fy = (camera['fx'], camera['fy']) if focal is None else (focal, focal)
    msg = CameraInfo(width=int(camera['width']), height=int(camera['height']), distortion_model='plumb_bob')
    msg.k = [fx, 0.0, camera['cx'], 0.0, fy, camera['cy'], 0.0, 0.0, 1.0]
    msg.header.stamp.sec, msg.header.stamp.nanosec = stamp_ns // _NS, stamp_ns % _NS
    return msg


@pytest.mark.slow
def test_localize_mode_publishes_verified_candidates_a_pose_and_markers(tmp_path: Path, ros_domain: int) -> None:
    checkpoint = tmp_path / 'tiny.pt'
    save_checkpoint(checkpoint, build_model(TINY_MODEL, seed=0))
    config = SimulationConfig(frame_rate_hz=5.0)
    mapping = _pipeline(checkpoint)
    _drive(mapping, list(TraverseSimulation(3, 'daytime', 1, route_length=60.0, config=config)))
    mapping.save_map(str(tmp_path / 'map'))
    queries = list(TraverseSimulation(3, 'daytime', 2, route_length=60.0, config=config))

    node = NodeProcess({'checkpoint': checkpoint, 'optimization': 'eager', 'torch_threads': 1,
                        'map_mode': 'localize', 'map_path': tmp_path / 'map', 'image_topic': '/test/image',
                        'event_topic': '/test/events', 'odom_topic': '/test/odom',
                        'camera_info_topic': '/test/camera_info', 'keyframe_interval_s': 1.0, 'k': 3,
                        'exclude_recent_s': 0.0, 'diagnostics_period_s': 0.5})
    context = rclpy.Context()
    rclpy.init(context=context)
    candidates: list[PointCloud2] = []
    poses: list[PoseWithCovarianceStamped] = []
    markers: list[MarkerArray] = []
    diagnostics: list[DiagnosticArray] = []
    try:
        node.wait_for('vpr_node ready', timeout_s=60)
        client = rclpy.create_node('vpr_node_verification_test', context=context)
        publishers = {topic: client.create_publisher(kind, topic, qos_profile_sensor_data)
                      for topic, kind in (('/test/image', Image), ('/test/events', PointCloud2),
                                          ('/test/odom', Odometry), ('/test/camera_info', CameraInfo))}
        client.create_subscription(PointCloud2, '/vpr_node/candidates', candidates.append, 50)
        client.create_subscription(PoseWithCovarianceStamped, '/vpr_node/pose', poses.append, 50)
        client.create_subscription(MarkerArray, '/vpr_node/markers', markers.append, 50)
        client.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append, 50)
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(client)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not (all(p.get_subscription_count() for p in publishers.values())
                                                   and client.count_publishers('/vpr_node/pose')):
            _spin(executor, 0.1)
        assert all(p.get_subscription_count() for p in publishers.values()), 'node subscriptions not discovered'
        for frame in queries:
            stamp = frame.stamp_ns + QUERY_OFFSET_NS
            events = frame.events.copy()
            events['t'] += QUERY_OFFSET_NS
            publishers['/test/camera_info'].publish(_camera_info(stamp))
            publishers['/test/events'].publish(events_msg(events, stamp))
            publishers['/test/odom'].publish(odometry_msg(frame.x, frame.y, stamp))
            publishers['/test/image'].publish(image_msg(frame.image, stamp))
            _spin(executor, 0.08)
        _spin(executor, 2.0)
        client.destroy_node()
    finally:
        rclpy.shutdown(context=context)
        returncode = node.stop()

    assert returncode == 0, node.output
    assert 'CameraInfo on /test/camera_info: 346x260 images' in node.output
    assert 'camera_to_base: the default, a forward-looking camera at the base origin' in node.output  # stated
    rows = [decode_candidate_pointcloud(msg) for msg in candidates]
    assert len(rows) >= 10, node.output
    verified = np.concatenate([r[r['verified'] == 1] for r in rows])
    assert len(verified) >= 0.5 * len(rows), f'{len(verified)} verified candidates in {len(rows)} queries'
    assert (verified['inliers'] >= MIN_INLIERS).all()
    assert np.isfinite(verified['qw']).all()  # with intrinsics: a relative rotation for every verified row
    unverified = np.concatenate([r[r['verified'] == 0] for r in rows])
    assert np.isnan(unverified['qw']).all()
    # The edge says what it is: essential rows carry a translation, rotation-only rows none,
    # and an unverified row ran and failed (verification is on), with its matches counted.
    assert set(verified['verify_method']) <= {VERIFY_METHODS.index('essential'), VERIFY_METHODS.index('rotation')}
    essential = verified['verify_method'] == VERIFY_METHODS.index('essential')
    assert np.isfinite(verified['tz'][essential]).all() and np.isnan(verified['tz'][~essential]).all()
    assert (unverified['verify_method'] == VERIFY_METHODS.index('failed')).all()
    assert (verified['verify_matches'] >= verified['inliers']).all()
    assert (verified['verify_modality'] == VERIFY_MODALITIES.index('intensity')).all()
    # The base frame (default camera_to_base: a forward-looking camera): the optical heading change is
    # the yaw about base z; each verified row has the documented variances; rotation-only rows none on x, y, z.
    for row in verified:
        optical = tuple(float(row[f'q{a}']) for a in 'xyzw')
        assert base_yaw(tuple(float(row[f'bq{a}']) for a in 'xyzw')) == pytest.approx(relative_yaw(optical), abs=1e-5)
        method = VERIFY_METHODS[row['verify_method']]
        expected = edge_variances(method, 'intensity', int(row['inliers']))
        assert [float(row[name]) for name in VARIANCE_FIELDS] == pytest.approx(expected, rel=1e-6)
    assert (verified['var_tx'][~essential] == np.float32(UNKNOWN_VARIANCE)).all()
    assert np.isfinite(verified['btx'][essential]).all() and np.isnan(unverified['var_yaw']).all()
    assert verified['consistent'].any() and not unverified['consistent'].any()

    # The example consumer: BetweenFactors of the verified and consistent rows with a pose, in the base frame.
    spec = importlib.util.spec_from_file_location('consumer', REPO / 'examples' / 'loop_closure_consumer.py')
    consumer = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(consumer)
    odometry = {frame.stamp_ns + QUERY_OFFSET_NS: (frame.x, frame.y, 0.0) for frame in queries}
    factors = []
    for msg, decoded in zip(candidates, rows, strict=True):
        stamp = msg.header.stamp.sec * _NS + msg.header.stamp.nanosec
        edges = consumer.between_factors(msg, query_position=odometry[stamp])
        chosen = decoded[(decoded['verified'] == 1) & (decoded['consistent'] == 1)]
        assert [f.key2 for f in edges] == chosen['place_id'].tolist()
        for factor, row in zip(edges, chosen, strict=True):
            assert factor.key1 == -1 and factor.stamp1_ns == stamp and factor.stamp2_ns == int(row['stamp_ns'])
            assert factor.measured.rotation_xyzw == pytest.approx([row[f'bq{a}'] for a in 'xyzw'])
            diagonal = np.diag(np.asarray(factor.covariance))
            assert diagonal[:3] == pytest.approx([row['var_roll'], row['var_pitch'], row['var_yaw']])  # GTSAM order
            if row['verify_method'] == VERIFY_METHODS.index('essential'):
                length = math.dist(odometry[stamp], (row['x'], row['y'], row['z']))
                assert np.linalg.norm(factor.measured.translation) == pytest.approx(length, rel=1e-5)
                assert (diagonal[3:] < UNKNOWN_VARIANCE).all()
            else:  # rotation only: no translation information
                assert factor.measured.translation == (0.0, 0.0, 0.0) and (diagonal[3:] == UNKNOWN_VARIANCE).all()
        factors += edges
    assert factors and len(factors) <= len(verified)

    truth = {frame.stamp_ns + QUERY_OFFSET_NS: (frame.x, frame.y) for frame in queries}
    assert len(poses) >= 0.5 * len(rows)
    errors = []
    for msg in poses:
        stamp = msg.header.stamp.sec * _NS + msg.header.stamp.nanosec
        where = truth[stamp]
        position = msg.pose.pose.position
        errors.append(math.hypot(position.x - where[0], position.y - where[1]))
        covariance = np.asarray(msg.pose.covariance).reshape(6, 6)
        sigma = np.sqrt(np.diag(covariance))
        assert 5.0 * 0.25 - 1e-9 <= sigma[0] <= 5.0 and sigma[0] == sigma[1] == sigma[2]
        assert msg.header.frame_id == 'map'
    # The pose is the matched place's: within two standard deviations (pose_sigma_m 5 m) always,
    # and mostly within the place spacing (1 s of driving, 2-3 m).
    assert max(errors) < 10.0 and np.median(errors) < 3.0, errors

    lines = [m for array in markers for m in array.markers]
    assert lines and all(m.type == m.LINE_LIST and len(m.points) % 2 == 0 for m in lines)
    assert len({m.id for m in lines}) == len(lines)  # every loop closure stays drawn
    for marker in lines:
        stamp = marker.header.stamp.sec * _NS + marker.header.stamp.nanosec
        start = marker.points[0]
        assert (start.x, start.y) == pytest.approx(truth[stamp], abs=1e-3)  # the query's odometry position

    status = [s for msg in diagnostics for s in msg.status if s.name == '/vpr_node: loop closure']
    values = {kv.key: kv.value for kv in status[-1].values}
    assert values['verification_intrinsics'] == 'camera_info' and int(values['camera_infos']) >= len(rows)
    assert int(values['verified_candidates']) == len(verified)


def test_a_zero_focal_length_camera_info_is_warned_once_and_said_in_diagnostics_until_a_good_one(
        tmp_path: Path, ros_domain: int) -> None:
    checkpoint = tmp_path / 'tiny.pt'
    save_checkpoint(checkpoint, build_model(TINY_MODEL, seed=0))
    node = _node(checkpoint, camera_info_topic='/test/camera_info')
    statuses: list[dict[str, str]] = []

    def collect(msg: DiagnosticArray) -> None:
        statuses.extend({'message': s.message, **{kv.key: kv.value for kv in s.values}}
                        for s in msg.status if s.name == '/vpr_node: loop closure')

    def last(key: str) -> str:
        return statuses[-1][key] if statuses else ''

    try:
        with _dds_client(node, 'vpr_node_camera_info_test') as (client, executor):
            infos = client.create_publisher(CameraInfo, '/test/camera_info', qos_profile_sensor_data)
            client.create_subscription(DiagnosticArray, '/diagnostics', collect, 50)
            bad, good = _camera_info(10**9, focal=0.0), _camera_info(10**9)
            # A camera repeats its CameraInfo: published until the node has taken more than a few.
            _spin_until(executor, lambda: last('verification_intrinsics_problem') and int(last('camera_infos')) > 5,
                        each_round=lambda: infos.publish(bad))
            during = statuses[-1]
            _spin_until(executor, lambda: last('verification_intrinsics') == 'camera_info',
                        each_round=lambda: infos.publish(good))
            after = statuses[-1]
    finally:
        returncode = node.stop()
    assert returncode == 0, node.output
    assert 'focal lengths must be positive, got fx=0.0' in during['verification_intrinsics_problem'], during
    assert during['verification_intrinsics'] == 'none' and int(during['camera_infos']) > 5
    assert 'unusable CameraInfo (camera focal lengths must be positive' in during['message']
    assert 'verification without intrinsics, no relative pose' in during['message']
    warned = [line for line in node.output.splitlines() if 'no usable calibration' in line]
    assert len(warned) == 1 and '[WARN]' in warned[0], node.output  # once, however many arrived
    assert 'verification falls back to a fundamental matrix or homography' in warned[0]
    assert after['verification_intrinsics_problem'] == '' and 'unusable CameraInfo' not in after['message']
    assert 'CameraInfo on /test/camera_info: 346x260 images, fx ' in node.output  # the good one, taken
