"""vpr_node as its own process under hostile conditions (issue 21): stamps, signals, sim time.

Each test starts the node with a 64x64 network and checks what a user sees from outside:
``/diagnostics`` over real DDS, the log, the exit code and the map on disk. A shutdown
save is held in progress deterministically by taking the map directory's writer lock
(``.lock``, an flock) from the test, so a second signal lands while the save waits; the
test goes on only after the node has logged each step, never after a fixed sleep.
"""

from __future__ import annotations

import fcntl
import os
import signal
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import Image, PointCloud2  # noqa: E402
from test_database_integrity import _edit_table_and_reseal  # noqa: E402
from test_pipeline_loop_closure import TINY_MODEL, image_msg  # noqa: E402
from test_vpr_node_dds import NodeProcess, _spin  # noqa: E402

from fe_fusion_vpr_ros.atomic import CURRENT_POINTER  # noqa: E402
from fe_fusion_vpr_ros.database import Place, PlaceDatabase  # noqa: E402
from fe_fusion_vpr_ros.network import build_model, save_checkpoint  # noqa: E402
from fe_fusion_vpr_ros.node.vpr_node import EXIT_MAP_NOT_SAVED  # noqa: E402

PLACES = 5
_STATUS = '/vpr_node: loop closure'
_WAITING = 'waiting for the writer holding'  # fe_fusion_vpr_ros.atomic, when a save finds the lock taken
_KEPT_SAVING = 'during shutdown: the map save goes on'


@pytest.fixture
def checkpoint_and_map(tmp_path: Path) -> tuple[Path, Path]:
    """A tiny network's checkpoint and a saved map of ``PLACES`` places for it."""
    model = build_model(TINY_MODEL, seed=0)
    checkpoint = tmp_path / 'tiny.pt'
    fingerprint = save_checkpoint(checkpoint, model)
    database = PlaceDatabase.create(model.descriptor_dim, fingerprint)
    database.add(np.random.default_rng(0).standard_normal((PLACES, model.descriptor_dim)).astype(np.float32),
                 [Place(stamp_ns=(i + 1) * 10**9) for i in range(PLACES)])
    database.save(tmp_path / 'map')
    return checkpoint, tmp_path / 'map'


def _node(checkpoint: Path, **parameters: object) -> NodeProcess:
    return NodeProcess({'checkpoint': checkpoint, 'optimization': 'eager', 'torch_threads': 1,
                        'image_topic': '/test/image', 'event_topic': '/test/events', 'camera_info_topic': '',
                        'diagnostics_period_s': 0.2, **parameters})


@contextmanager
def _writer_lock(root: Path) -> Iterator[None]:
    """Hold the versioned directory's writer lock, as another process's save would."""
    fd = os.open(root / '.lock', os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def _current(root: Path) -> str | None:
    pointer = root / CURRENT_POINTER
    return pointer.read_text().strip() if pointer.exists() else None


@pytest.mark.parametrize('signals', [(signal.SIGINT, signal.SIGINT), (signal.SIGTERM, signal.SIGINT)],
                         ids=['SIGINT-SIGINT', 'SIGTERM-SIGINT'])
def test_a_second_signal_during_the_shutdown_save_does_not_abandon_it(
        checkpoint_and_map: tuple[Path, Path], signals: tuple[signal.Signals, signal.Signals],
        ros_domain: int) -> None:
    checkpoint, map_path = checkpoint_and_map
    before = _current(map_path)
    node = _node(checkpoint, map_path=map_path, save_map_path=map_path)
    try:
        node.wait_for('vpr_node ready', timeout_s=60)
        with _writer_lock(map_path):
            node.process.send_signal(signals[0])
            node.wait_for(_WAITING, timeout_s=30)  # the shutdown save has started and waits for the lock
            node.process.send_signal(signals[1])
            node.wait_for(_KEPT_SAVING, timeout_s=30)
        returncode = node.process.wait(timeout=60)  # the lock is free: the save can finish
    finally:
        node.stop()
    assert returncode == 0, node.output
    assert f'saved {PLACES} places to {map_path}' in node.output
    assert _current(map_path) not in (None, before), 'the shutdown save published no new version'
    assert len(PlaceDatabase.load(map_path, model_fingerprint=None, dimension=None)) == PLACES


def test_a_shutdown_save_past_its_timeout_says_what_was_not_saved_and_exits_non_zero(
        checkpoint_and_map: tuple[Path, Path], tmp_path: Path, ros_domain: int) -> None:
    checkpoint, map_path = checkpoint_and_map
    target = tmp_path / 'elsewhere'  # holds none of the node's places yet
    target.mkdir()
    node = _node(checkpoint, map_path=map_path, save_map_path=target, shutdown_save_timeout_s=1.0)
    try:
        node.wait_for('vpr_node ready', timeout_s=60)
        with _writer_lock(target):  # held until the node has exited: the save can never finish
            node.process.send_signal(signal.SIGTERM)
            node.wait_for(_WAITING, timeout_s=30)
            node.process.send_signal(signal.SIGINT)
            returncode = node.process.wait(timeout=60)
    finally:
        node.stop()
    assert returncode == EXIT_MAP_NOT_SAVED, node.output
    assert f'the map save to {target} did not finish within 1 s' in node.output
    assert f'{PLACES} of its {PLACES} places are not saved' in node.output
    assert _current(target) is None


def test_a_map_holding_a_negative_stamp_is_refused_at_start_naming_the_file(
        checkpoint_and_map: tuple[Path, Path], ros_domain: int) -> None:
    checkpoint, map_path = checkpoint_and_map
    _edit_table_and_reseal(map_path, 'UPDATE places SET stamp_ns = -5000000000 WHERE id = 2')  # digests pass
    node = _node(checkpoint, map_path=map_path, map_mode='localize')
    try:
        returncode = node.process.wait(timeout=60)
    finally:
        node.stop()
    assert returncode == 1, node.output
    assert 'cannot start' in node.output and 'places.sqlite: 1 place(s) have a stamp_ns' in node.output
    assert 'place id 2, stamp_ns -5000000000' in node.output


def _spin_until(executor: rclpy.executors.Executor, done: Callable[[], bool], *,
                each_round: Callable[[], object] | None = None, timeout_s: float = 30.0) -> None:
    """Spin until ``done()`` or ``timeout_s``; ``each_round`` runs before each 0.3 s round (re-publishing)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not done():
        if each_round is not None:
            each_round()
        _spin(executor, 0.3)


@contextmanager
def _dds_client(node: NodeProcess, name: str) -> Iterator[tuple[object, rclpy.executors.Executor]]:
    """The test's own rclpy context, node and executor once ``node`` is ready; all shut down after the block."""
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node.wait_for('vpr_node ready', timeout_s=120)
        client = rclpy.create_node(name, context=context)
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(client)
        yield client, executor
        client.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def _watch(parameters: dict[str, object], checkpoint: Path,
           batches: tuple[list[Image], ...] = ()) -> tuple[list[dict[str, str]], str]:
    """Run a node, publish each batch of images and return its /diagnostics statuses and its output.

    A batch is published, and published again while sensor-data QoS may have dropped it,
    until ``rejected_images`` has grown past its value before the batch (within a bounded
    wait); then three more statuses are awaited: diagnostics go on. Each status is its
    values plus ``message``.
    """
    node = _node(checkpoint, **parameters)
    statuses: list[dict[str, str]] = []

    def collect(msg: DiagnosticArray) -> None:
        statuses.extend({'message': s.message, **{kv.key: kv.value for kv in s.values}}
                        for s in msg.status if s.name == _STATUS)

    def rejected() -> int:
        return int(statuses[-1]['rejected_images']) if statuses else 0

    try:
        with _dds_client(node, 'vpr_node_robustness_test') as (client, executor):
            images = client.create_publisher(Image, '/test/image', qos_profile_sensor_data)
            client.create_subscription(DiagnosticArray, '/diagnostics', collect, 50)
            for batch in batches:
                before = rejected()
                _spin_until(executor, lambda before=before: rejected() > before,
                            each_round=lambda batch=batch: [images.publish(msg) for msg in batch])
            seen = len(statuses)
            _spin_until(executor, lambda: len(statuses) >= seen + 3)
    finally:
        returncode = node.stop()
    assert returncode == 0, node.output
    return statuses, node.output


def test_images_stamped_before_the_epoch_or_with_a_second_of_nanoseconds_are_rejected_not_mapped(
        checkpoint_and_map: tuple[Path, Path], tmp_path: Path, ros_domain: int) -> None:
    checkpoint, _ = checkpoint_and_map
    image = np.zeros((64, 64), np.uint8)
    negative, long_nanosec = image_msg(image, 10**9), image_msg(image, 10**9)
    negative.header.stamp.sec = -5
    long_nanosec.header.stamp.nanosec = 2**32 - 1  # would be 1 s + 4.29 s
    statuses, output = _watch({'save_map_path': tmp_path / 'slam'}, checkpoint, ([negative], [long_nanosec]))
    last = statuses[-1]
    assert int(last['rejected_images']) >= 2 and int(last['images']) == 0, last  # each batch was rejected
    assert int(last['map_size']) == 0 and int(last['keyframes']) == 0
    assert 'messages rejected' in last['message']
    assert '/test/image header.stamp: sec -5, nanosec 0; expected a time since the Unix epoch' in output
    assert 'saved 0 places' in output  # nothing of the bad images reached the map


def test_sim_time_without_clock_keeps_diagnostics_publishing_and_says_the_clock_is_missing(
        checkpoint_and_map: tuple[Path, Path], ros_domain: int) -> None:
    checkpoint, _ = checkpoint_and_map
    statuses, output = _watch({'use_sim_time': True}, checkpoint)
    assert len(statuses) >= 3, output
    assert all('no /clock has arrived' in status['message'] for status in statuses)
    assert statuses[-1]['time_source'] == 'sim time, no /clock'


def test_sigint_while_the_background_index_upgrade_runs_waits_for_it_and_saves_the_new_index(
        tmp_path: Path, ros_domain: int) -> None:
    """A 30,000-place exact map and index_upgrade_places 1: the first keyframe starts the hnsw rebuild.

    The node is stopped as soon as it has answered that keyframe, while the rebuild (seconds
    of FAISS work on a background thread; the probe saw SIGABRT when the process ended under
    it) runs: the node must wait for it, then save the map with the new index, and exit 0.
    """
    from geometry_msgs.msg import PoseArray
    from sensor_msgs.msg import PointCloud2
    from test_pipeline_loop_closure import events_msg

    from fe_fusion_vpr_ros.sim import SimulationConfig, TraverseSimulation

    model = build_model(TINY_MODEL, seed=0)
    checkpoint = tmp_path / 'tiny.pt'
    fingerprint = save_checkpoint(checkpoint, model)
    places = 30_000
    database = PlaceDatabase.create(model.descriptor_dim, fingerprint)
    database.add(np.random.default_rng(0).standard_normal((places, model.descriptor_dim)).astype(np.float32),
                 [Place(stamp_ns=(i + 1) * 10**6) for i in range(places)])
    map_path = tmp_path / 'map'
    database.save(map_path)
    del database
    frames = list(TraverseSimulation(3, 'daytime', 1, route_length=60.0,
                                     config=SimulationConfig(frame_rate_hz=5.0, duration_s=3.0)))
    offset = 10**12  # after every place of the map
    node = _node(checkpoint, map_path=map_path, save_map_path=map_path, index_upgrade_places=1,
                 keyframe_interval_s=0.2, exclude_recent_s=0.0, k=1, shutdown_save_timeout_s=600.0)
    answers: list[PoseArray] = []
    published = iter(range(10**6))
    try:
        with _dds_client(node, 'vpr_node_upgrade_test') as (client, executor):
            images = client.create_publisher(Image, '/test/image', qos_profile_sensor_data)
            events = client.create_publisher(PointCloud2, '/test/events', qos_profile_sensor_data)
            client.create_subscription(PoseArray, '/vpr_node/candidate_poses', answers.append, 10)

            def publish_next_frame() -> None:
                frame = frames[next(published) % len(frames)]
                shifted = frame.events.copy()
                shifted['t'] += offset
                events.publish(events_msg(shifted, frame.stamp_ns + offset))
                images.publish(image_msg(frame.image, frame.stamp_ns + offset))

            _spin_until(executor, lambda: bool(answers), each_round=publish_next_frame, timeout_s=60)
            assert answers, node.output
            node.process.send_signal(signal.SIGINT)  # the rebuild started before that answer went out
        returncode = node.process.wait(timeout=300)
    finally:
        node.stop()
    assert returncode == 0, node.output
    saved = PlaceDatabase.load(map_path, model_fingerprint=None, dimension=None)
    assert saved.index_spec.kind == 'hnsw' and len(saved) > places, node.output  # the save waited for it
    assert 'waiting up to 300 s for the background index upgrade to finish' in node.output


def test_a_map_saved_in_another_sessions_odom_is_served_renamed_in_localize_and_refused_in_slam(
        checkpoint_and_map: tuple[Path, Path], ros_domain: int) -> None:
    """Issue 20: a slam map saved in odom was served by a later session as its own odom."""
    checkpoint, map_path = checkpoint_and_map
    database = PlaceDatabase.load(map_path, model_fingerprint=None, dimension=None)
    database.reference_frame = {'frame_id': 'odom', 'session': '20261220T130000Z'}
    database.save(map_path)
    refused = _node(checkpoint, map_path=map_path)  # slam: would continue it with this session's odom
    try:
        returncode = refused.process.wait(timeout=60)
    finally:
        refused.stop()
    assert returncode == 1, refused.output
    assert "cannot start: map_path" in refused.output
    assert "its positions are in 'odom' of session 20261220T130000Z" in refused.output

    node = _node(checkpoint, map_path=map_path, map_mode='localize', exclude_recent_s=0.0)
    clouds: list[PointCloud2] = []
    stamp = [100 * 10**9]

    def publish(images: object) -> None:
        stamp[0] += 10**9  # one keyframe a second
        images.publish(image_msg(np.full((64, 64), stamp[0] // 10**9 % 200, np.uint8), stamp[0]))

    try:
        with _dds_client(node, 'vpr_node_frames_test') as (client, executor):
            images = client.create_publisher(Image, '/test/image', qos_profile_sensor_data)
            client.create_subscription(PointCloud2, '/vpr_node/candidates', clouds.append, 10)
            _spin_until(executor, lambda: bool(clouds), each_round=lambda: publish(images))
    finally:
        returncode = node.stop()
    assert returncode == 0, node.output
    assert clouds, node.output
    assert {cloud.header.frame_id for cloud in clouds} == {'odom@20261220T130000Z'}
    assert "holds positions in 'odom' of an earlier session" in node.output
