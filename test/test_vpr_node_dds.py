"""vpr_node over real DDS: the node runs as its own process, this test is camera and consumer.

Simulated frames, PointCloud2 events and odometry of one stretch of road are published
twice (the second pass 20 s of image time later); the node must answer every keyframe on
``~/candidates`` and ``~/candidate_poses``, find the first pass on the second, report its
counters on ``/diagnostics``, count a broken image, save its map on request and on SIGINT
and exit 0. A 64x64 network keeps it fast; every wait is bounded.
"""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseArray  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import Image, PointCloud2  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from test_pipeline_loop_closure import TINY_MODEL, events_msg, image_msg, odometry_msg  # noqa: E402

from fe_fusion_vpr_ros.database import PlaceDatabase  # noqa: E402
from fe_fusion_vpr_ros.network import build_model, initialize_netvlad, save_checkpoint  # noqa: E402
from fe_fusion_vpr_ros.node.processes import ChildProcess, node_command  # noqa: E402
from fe_fusion_vpr_ros.sim import SimulationConfig, TraverseSimulation  # noqa: E402
from fe_fusion_vpr_ros.sim.dvs import DvsConfig  # noqa: E402
from fe_fusion_vpr_ros.testing.textured_inputs import textured_batch  # noqa: E402
from msg_adapters import decode_candidate_pointcloud  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
PASS_OFFSET_NS = 20_000_000_000
_NS = 1_000_000_000


class NodeProcess(ChildProcess):
    """``python -m fe_fusion_vpr_ros.node.vpr_node`` with these parameters, its output collected."""

    def __init__(self, parameters: dict[str, object]) -> None:
        super().__init__('vpr_node', node_command(parameters))


def _spin(executor: rclpy.executors.Executor, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)


@pytest.mark.slow
def test_node_answers_keyframes_over_dds_and_saves_its_map(tmp_path: Path, ros_domain: int) -> None:
    checkpoint = tmp_path / 'tiny.pt'
    # The node's path is under test, not recognition, but a random network whose NetVLAD
    # centroids sit nowhere near its features gives every frame nearly the same descriptor
    # (cosine 0.998 between any two), so arrival-time noise picked the match: k-means
    # centroids from textured inputs spread the descriptors apart.
    model = build_model(TINY_MODEL, seed=0)
    initialize_netvlad(model, [textured_batch(list(range(16)), 64, 64, model.config.normalization)], per_image=64)
    fingerprint = save_checkpoint(checkpoint, model)
    # A DVS threshold of 0.5 (not 0.2) keeps an event message near 0.4 MB: at 1.3 MB best-effort
    # DDS on one host lost about a fifth of them, and a revisit whose events were lost on one
    # pass is another input to the network.
    frames = list(TraverseSimulation(3, 'daytime', 1, route_length=60.0, config=SimulationConfig(
        frame_rate_hz=5.0, duration_s=6.0, dvs=DvsConfig(threshold_mean=0.5))))
    map_path = tmp_path / 'map'
    node = NodeProcess({'checkpoint': checkpoint, 'optimization': 'eager', 'torch_threads': 1,
                        'image_topic': '/test/image', 'event_topic': '/test/events', 'odom_topic': '/test/odom',
                        'keyframe_interval_s': 0.5, 'exclude_recent_s': 5.0, 'k': 3,
                        'diagnostics_period_s': 0.5, 'save_map_path': map_path,
                        # The next frame's events (80 ms later) close a window: its own
                        # events, up to 1.3 MB over DDS, must never count as late.
                        'max_latency_s': 0.5})
    context = rclpy.Context()
    rclpy.init(context=context)
    candidates: list[PointCloud2] = []
    poses: list[PoseArray] = []
    diagnostics: list[DiagnosticArray] = []
    try:
        node.wait_for('vpr_node ready', timeout_s=60)
        client = rclpy.create_node('vpr_node_test', context=context)
        publishers = {topic: client.create_publisher(kind, topic, qos_profile_sensor_data)
                      for topic, kind in (('/test/image', Image), ('/test/events', PointCloud2),
                                          ('/test/odom', Odometry))}
        client.create_subscription(PointCloud2, '/vpr_node/candidates', candidates.append, 50)
        client.create_subscription(PoseArray, '/vpr_node/candidate_poses', poses.append, 50)
        client.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append, 50)
        save = client.create_client(Trigger, '/vpr_node/save_map')
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(client)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not (
                all(p.get_subscription_count() for p in publishers.values()) and client.count_publishers(
                    '/vpr_node/candidates') and save.service_is_ready()):
            _spin(executor, 0.1)
        assert all(p.get_subscription_count() for p in publishers.values()), 'node subscriptions not discovered'

        broken = image_msg(frames[0].image, frames[0].stamp_ns)
        broken.encoding = 'no_such_encoding'
        for _ in range(3):
            publishers['/test/image'].publish(broken)
        published: list[int] = []
        for offset in (0, PASS_OFFSET_NS):
            for frame in frames:
                stamp = frame.stamp_ns + offset
                events = frame.events.copy()
                events['t'] += offset
                publishers['/test/events'].publish(events_msg(events, stamp))
                publishers['/test/odom'].publish(odometry_msg(frame.x, frame.y, stamp))
                publishers['/test/image'].publish(image_msg(frame.image, stamp))
                published.append(stamp)
                _spin(executor, 0.08)
        _spin(executor, 2.0)
        assert save.service_is_ready()
        future = save.call_async(Trigger.Request())
        executor.spin_until_future_complete(future, timeout_sec=20)
        client.destroy_node()
    finally:
        rclpy.shutdown(context=context)
        returncode = node.stop()

    assert returncode == 0, node.output
    assert future.done() and future.result().success, node.output
    assert len(candidates) >= 10 and len(poses) >= 10, node.output
    second_pass = matched = 0
    second_pass_lengths = []
    positions = {frame.stamp_ns: (frame.x, frame.y) for frame in frames}
    for msg in candidates:
        stamp = msg.header.stamp.sec * _NS + msg.header.stamp.nanosec
        assert stamp in published and msg.header.frame_id == 'map'
        rows = decode_candidate_pointcloud(msg)
        assert len(rows) <= 3 and (np.diff(rows['similarity']) <= 0).all()
        assert (np.abs(rows['stamp_ns'] - stamp) > 5 * _NS).all()  # the exclusion window
        if stamp - frames[0].stamp_ns >= PASS_OFFSET_NS:
            second_pass += 1
            second_pass_lengths += rows['sequence_length'][:1].tolist()
            # Which first-pass frames became keyframes depends on DDS timing (the worker
            # drops older keyframes when busy), so judge the match by place, not by stamp.
            where = positions[stamp - PASS_OFFSET_NS]
            matched += bool(len(rows)) and np.hypot(rows['x'][0] - where[0], rows['y'][0] - where[1]) <= 5.0
    assert second_pass >= 5 and matched >= 0.7 * second_pass, f'{matched} of {second_pass} revisits found'
    # 14 s without images lie between the passes (sequence_max_gap_s 10): the second pass's
    # sequences start again rather than run on from the first pass's last keyframes.
    assert second_pass_lengths[:3] == [1, 2, 3], second_pass_lengths
    # The README's numpy-only consumer reads the same rows the adapter decodes.
    spec = importlib.util.spec_from_file_location('consumer', REPO / 'examples' / 'loop_closure_consumer.py')
    consumer = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(consumer)
    query_ids = []
    for msg in candidates:
        rows, points = decode_candidate_pointcloud(msg), consumer.rows(msg)
        assert points['place_id'].tolist() == rows['place_id'].tolist()
        assert (points['place_stamp_sec'].astype(np.int64) * _NS + points['place_stamp_nanosec']).tolist() == \
            rows['stamp_ns'].tolist()
        # No intrinsics here: verified rows have inliers but no pose, so no BetweenFactor.
        assert consumer.between_factors(msg, verified_only=False, consistent_only=False) == []
        query_ids += points['query_place_id'].tolist()
    assert query_ids and min(query_ids) >= 0 and query_ids == sorted(query_ids)  # slam: the query's own id
    assert any(len(msg.poses) for msg in poses)
    status = [s for msg in diagnostics for s in msg.status if s.name == '/vpr_node: loop closure']  # fully qualified
    assert status, 'no vpr_node status on /diagnostics'
    values = {kv.key: kv.value for kv in status[-1].values}
    assert int(values['queries']) >= len(candidates) - 1 and int(values['map_size']) >= 10
    assert int(values['rejected_images']) >= 1 and int(values['rejected_events']) == 0
    assert 'dropped_keyframes' in values and float(values['last_latency_s']) > 0
    assert int(values['decoder_messages']) > 0 and 'frames_late_events' in values and 'images_age_s' in values
    assert 'images_hz' in values and 'event_messages_hz' in values and 'dds_lost_events' in values
    assert max(float(v['images_hz']) for v in ({kv.key: kv.value for kv in s.values} for s in status)) > 1.0
    saved = PlaceDatabase.load(map_path, model_fingerprint=fingerprint, dimension=None)
    assert len(saved) >= int(values['map_size'])
    assert 'saved' in node.output
