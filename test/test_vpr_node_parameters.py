"""vpr_node parameters: typed declarations, runtime changes, fatal start-up errors.

The node is built in this process on its own rclpy context (no traffic is needed to
check parameters); the fatal cases run ``python -m fe_fusion_vpr_ros.node.vpr_node`` and
check its exit code and message, as a user would see them.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip('rclpy')
from rclpy.parameter import Parameter  # noqa: E402
from test_pipeline_loop_closure import TINY_MODEL  # noqa: E402

from fe_fusion_vpr_ros.database import PlaceDatabase  # noqa: E402
from fe_fusion_vpr_ros.errors import ConfigError  # noqa: E402
from fe_fusion_vpr_ros.network import build_model, save_checkpoint  # noqa: E402
from fe_fusion_vpr_ros.node.vpr_node import NodeConfig, VprNode, event_message_class  # noqa: E402
from fe_fusion_vpr_ros.pipeline import PipelineConfig  # noqa: E402


@pytest.fixture(scope='module')
def checkpoints(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, str]:
    folder = tmp_path_factory.mktemp('node_checkpoints')
    first, second = folder / 'a.pt', folder / 'b.pt'
    fingerprint = save_checkpoint(first, build_model(TINY_MODEL, seed=0))
    save_checkpoint(second, build_model(TINY_MODEL, seed=1))
    return first, second, fingerprint


def _run_node(*parameters: str) -> subprocess.CompletedProcess:
    args = [item for parameter in parameters for item in ('-p', parameter)]
    return subprocess.run([sys.executable, '-m', 'fe_fusion_vpr_ros.node.vpr_node', '--ros-args', *args],
                          capture_output=True, text=True, timeout=120, check=False)


def test_every_setting_is_a_described_parameter_and_only_dynamic_ones_change(checkpoints: tuple,
                                                                            ros_domain: int) -> None:
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        # exclude_recent_s:=30 is an integer as ROS users type it: accepted for a float setting.
        overrides = [Parameter('checkpoint', value=str(checkpoints[0])), Parameter('optimization', value='eager'),
                     Parameter('exclude_recent_s', value=30)]
        node = VprNode(context=context, parameter_overrides=overrides)
        try:
            names = {f for cls in (PipelineConfig, NodeConfig) for f in cls.__dataclass_fields__}
            descriptors = node.describe_parameters(sorted(names))
            assert all(d.description for d in descriptors)
            assert {d.name for d in descriptors if not d.read_only} == PipelineConfig.dynamic_fields()
            assert node.set_parameters([Parameter('k', value=9)])[0].successful
            assert node.pipeline.config.k == 9
            refused = node.set_parameters([Parameter('min_similarity', value=3.0)])[0]
            assert not refused.successful and 'min_similarity' in refused.reason
            assert not node.set_parameters([Parameter('map_mode', value='localize')])[0].successful
            assert not node.set_parameters([Parameter('k', value='many')])[0].successful  # typed
            assert node.pipeline.config.k == 9 and node.pipeline.config.map_mode == 'slam'
            assert node.pipeline.config.exclude_recent_s == 30.0
            # The attacks of issue 12: values that overflowed a clock or FAISS are refused, not applied.
            for name, value in (('keyframe_interval_s', 1e300), ('exclude_recent_s', 1e300), ('k', 10**12)):
                assert not node.set_parameters([Parameter(name, value=value)])[0].successful
            assert node.set_parameters([Parameter('keyframe_interval_s', value=2)])[0].successful  # int for float
            assert node.pipeline.config.keyframe_interval_s == 2.0 and node.pipeline.config.k == 9
            ranges = {d.name: d for d in node.describe_parameters(['k', 'min_similarity'])}
            assert (ranges['k'].integer_range[0].from_value, ranges['k'].integer_range[0].to_value) == (1, 1000)
            assert ranges['min_similarity'].floating_point_range[0].to_value == 1.0
        finally:
            node.close()
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def test_event_message_types_are_a_registry_with_clear_errors() -> None:
    from sensor_msgs.msg import PointCloud2

    assert event_message_class('sensor_msgs/msg/PointCloud2') is PointCloud2
    with pytest.raises(ConfigError, match=r'expected one of .*dvs_msgs/msg/EventArray'):
        event_message_class('sensor_msgs/msg/Image')
    if importlib.util.find_spec('dvs_msgs') is None:
        with pytest.raises(ConfigError, match=r"'dvs_msgs' is not installed.*sensor_msgs/msg/PointCloud2"):
            event_message_class('dvs_msgs/msg/EventArray')


@pytest.mark.slow
def test_a_map_of_another_network_or_a_bad_parameter_is_fatal_at_start(checkpoints: tuple, tmp_path: Path,
                                                                      ros_domain: int) -> None:
    first, second, fingerprint = checkpoints
    map_path = tmp_path / 'map'
    PlaceDatabase.create(TINY_MODEL['netvlad_clusters'] * TINY_MODEL['fusion_channels'], fingerprint).save(map_path)
    result = _run_node(f'checkpoint:={second}', 'optimization:=eager', 'map_mode:=localize',
                       f'map_path:={map_path}')
    assert result.returncode == 1
    assert 'cannot start' in result.stderr + result.stdout and fingerprint in result.stderr + result.stdout
    result = _run_node(f'checkpoint:={first}', 'optimization:=eager', 'keyframe_interval_s:=often')
    assert result.returncode == 1 and 'keyframe_interval_s: expected float' in result.stderr + result.stdout
    result = _run_node(f'checkpoint:={first}', 'optimization:=eager', 'k:=1000000000000')
    assert result.returncode == 1 and 'parameter k: expected a value in [1, 1000]' in result.stderr + result.stdout
    assert 'Traceback' not in result.stderr + result.stdout
    # camera_to_base that is no rotation: a quaternion of norm 1.25, or a NaN, names its parameters.
    result = _run_node(f'checkpoint:={first}', 'optimization:=eager', 'camera_to_base_qw:=0.9')
    output = result.stderr + result.stdout
    assert result.returncode == 1 and 'camera_to_base_qx, camera_to_base_qy, camera_to_base_qz, camera_to_base_qw' \
        in output and 'not a rotation quaternion' in output and 'Traceback' not in output
    result = _run_node(f'checkpoint:={first}', 'optimization:=eager', 'camera_to_base_qx:=.nan')
    output = result.stderr + result.stdout
    assert result.returncode == 1 and 'parameter camera_to_base_qx: expected a value in' in output, output


def test_compressed_images_are_chosen_by_topic_name_or_parameter() -> None:
    from sensor_msgs.msg import CompressedImage, Image

    assert NodeConfig().image_class is Image
    assert NodeConfig(image_topic='/dvs/image_raw/compressed').image_class is CompressedImage
    assert NodeConfig(image_topic='/camera/jpeg', compressed=True).image_class is CompressedImage
    with pytest.raises(ConfigError, match='diagnostics_period_s'):
        NodeConfig(diagnostics_period_s=0.0)


class _Exploding:
    """A message whose every field access raises something that is not the package's error."""

    def __getattr__(self, name: str) -> object:
        raise ZeroDivisionError(name)


def test_no_message_or_dead_worker_ends_the_node(checkpoints: tuple, ros_domain: int) -> None:
    from diagnostic_msgs.msg import DiagnosticStatus

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        overrides = [Parameter('checkpoint', value=str(checkpoints[0])), Parameter('optimization', value='eager'),
                     Parameter('odom_topic', value='/odom'), Parameter('stale_input_s', value=0.05)]
        node = VprNode(context=context, parameter_overrides=overrides)
        try:
            node._on_image(_Exploding())  # a bug-like failure: counted, logged, survived
            node._on_events(b'\x00\x01')  # truncated CDR
            node._on_odometry(_Exploding())
            stats = node.pipeline.stats
            assert (stats.rejected_images, stats.rejected_events, stats.rejected_odometry) == (1, 1, 1)
            assert node.internal_errors == 2  # the two ZeroDivisionErrors; the bad bytes are bad input
            time.sleep(0.1)  # past stale_input_s without a message
            status = node._diagnostic_array().status[0]
            assert status.level == DiagnosticStatus.WARN and 'no images for over' in status.message
            node._worker.stop()  # the worker thread gone: reported at ERROR and restarted
            status = node._diagnostic_array().status[0]
            assert status.level == DiagnosticStatus.ERROR and node._worker.alive and node.worker_restarts == 1
        finally:
            node.close()
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def test_a_slow_map_save_neither_stalls_the_subscriptions_nor_fails_the_service(checkpoints: tuple, ros_domain: int,
                                                                               tmp_path: Path) -> None:
    import threading

    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import PointCloud2
    from std_srvs.srv import Trigger

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        overrides = [Parameter('checkpoint', value=str(checkpoints[0])), Parameter('optimization', value='eager'),
                     Parameter('image_topic', value='/slow_save/image'),
                     Parameter('event_topic', value='/slow_save/events'),
                     Parameter('save_map_path', value=str(tmp_path / 'map'))]
        node = VprNode(context=context, parameter_overrides=overrides)
        client = rclpy.create_node('slow_save_client', context=context)
        executor = SingleThreadedExecutor(context=context)  # the executor main() spins
        try:
            release = threading.Event()
            real_save = node.pipeline.save_map

            def slow_save() -> Path:
                release.wait(20)
                return real_save()

            node.pipeline.save_map = slow_save
            save = client.create_client(Trigger, '/vpr_node/save_map')
            events = client.create_publisher(PointCloud2, '/slow_save/events', qos_profile_sensor_data)
            executor.add_node(node)
            executor.add_node(client)
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline and not (save.service_is_ready() and events.get_subscription_count()):
                executor.spin_once(timeout_sec=0.05)
            future = save.call_async(Trigger.Request())
            deadline = time.monotonic() + 1.0
            while time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
            assert not future.done()  # the save waits for release
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline and node.pipeline.stats.rejected_events < 20:
                events.publish(PointCloud2())  # no event fields: each one counted as rejected
                executor.spin_once(timeout_sec=0.05)
            assert node.pipeline.stats.rejected_events >= 20 and not future.done()
            release.set()
            executor.spin_until_future_complete(future, timeout_sec=20)
            assert future.done() and future.result().success, future.result()
            assert (tmp_path / 'map').exists()
        finally:
            release.set()
            executor.shutdown()
            client.destroy_node()
            node.close()
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
