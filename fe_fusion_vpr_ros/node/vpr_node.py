"""``vpr_node``: live loop-closure candidates from a frame + event camera.

The node only wires ROS to :class:`fe_fusion_vpr_ros.pipeline.LoopClosurePipeline`: it
declares one typed parameter per :class:`PipelineConfig` / :class:`NodeConfig` field
(:mod:`fe_fusion_vpr_ros.node.parameters`), converts each message to plain data at its
boundary (:mod:`msg_adapters`: images to grayscale arrays, odometry to stamped poses; event
messages are taken raw, as the serialized bytes the pipeline decodes the same way as a bag
record), feeds the pipeline with the node clock, hands keyframes to a
:class:`NewestKeyframeWorker` (so the network never blocks a subscription) and publishes what
comes back: the candidates cloud and its pose array, in localize mode a ``~/pose`` from the
best verified match, a line marker from each query to its verified matches, and the
pipeline's health (:class:`~fe_fusion_vpr_ros.pipeline.HealthMonitor`) on ``/diagnostics``.
A ``sensor_msgs/CameraInfo`` topic, when one is published, gives verification its
intrinsics and fixes the image size. A bad message is logged (throttled), counted by the
pipeline and skipped; the node keeps running. A map that does not fit the network, or an
invalid parameter, is fatal at start-up (exit code 1); a shutdown save that fails or runs
out of time while places are not saved ends it with :data:`EXIT_MAP_NOT_SAVED`.
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, Pose, PoseArray, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import InvalidHandle
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos_overriding_options import QoSOverridingOptions
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2, PointField
from std_msgs.msg import Header
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from fe_fusion_vpr_ros.errors import ConfigError, FeFusionVprError
from fe_fusion_vpr_ros.node.parameters import apply_parameter_changes, declare_config
from fe_fusion_vpr_ros.node.qos import sensor_qos
from fe_fusion_vpr_ros.node.tf_mounting import TfMounting, tf2_buffer
from fe_fusion_vpr_ros.pipeline import (
    CallerCounters,
    HealthLevel,
    HealthMonitor,
    Keyframe,
    LoopClosurePipeline,
    LoopClosureResult,
    LostMessages,
    NewestKeyframeWorker,
    Note,
    PipelineConfig,
    mounting_note,
    startup_notes,
    verification_notes,
)
from fe_fusion_vpr_ros.settings import check_ranges, setting
from msg_adapters import (
    fill_candidate_pointcloud,
    fill_candidate_pose_array,
    fill_loop_closure_marker,
    fill_pose_with_covariance,
    message_to_gray,
    pose_message_to_pose,
    stamp_to_ns,
)
from msg_adapters.events import EVENT_MESSAGE_FORMATS
from msg_adapters.registry import lookup

__all__ = ['EXIT_MAP_NOT_SAVED', 'NodeConfig', 'VprNode', 'event_message_class', 'main']

#: Exit code of a node whose shutdown save failed or ran out of time while its map held
#: places that ``save_map_path`` does not (1 is a failed start, 0 a clean stop).
EXIT_MAP_NOT_SAVED = 2

_POLL_PERIOD_S = 0.02  # frames whose event wait ran out are picked up at least this often
# A callback also takes the messages queued behind its own, for at most this long (timers wait meanwhile).
_DRAIN_BUDGET_S = _POLL_PERIOD_S
_LOG_THROTTLE_S = 5.0
_DIAGNOSTIC_LEVELS = {HealthLevel.OK: DiagnosticStatus.OK, HealthLevel.WARN: DiagnosticStatus.WARN,
                      HealthLevel.ERROR: DiagnosticStatus.ERROR}


def event_message_class(name: str) -> type:
    """The rclpy class of ``event_msg_type`` (any type of the event registry), imported now."""
    module, cls = lookup(EVENT_MESSAGE_FORMATS, name, what='event_msg_type', error=ConfigError).python_module_and_class
    try:
        return getattr(importlib.import_module(module), cls)
    except ImportError as err:
        installed = [key for key, entry in sorted(EVENT_MESSAGE_FORMATS.items())
                     if importlib.util.find_spec(entry.python_module_and_class[0].split('.')[0]) is not None]
        msg = (f'event_msg_type {name}: the Python package {module.split(".")[0]!r} is not installed '
               f'(install it or source its workspace); installed here: {", ".join(installed)}')
        raise ConfigError(msg) from err


@dataclass(frozen=True)
class NodeConfig:
    """The node's wiring (all read-only); the pipeline's settings are :class:`PipelineConfig`."""

    image_topic: str = setting('/dvs/image_raw', 'sensor_msgs/Image topic (CompressedImage when it ends with '
                               '/compressed or compressed is true)')
    compressed: bool = setting(False, 'image_topic carries sensor_msgs/CompressedImage')
    event_topic: str = setting('/dvs/events', 'event topic')
    event_msg_type: str = setting(
        'sensor_msgs/msg/PointCloud2', f'event message type: {", ".join(sorted(EVENT_MESSAGE_FORMATS))}')
    odom_topic: str = setting('', 'nav_msgs/Odometry topic giving place positions (and min_travel_m); empty = none')
    camera_info_topic: str = setting(
        '/dvs/camera_info', 'sensor_msgs/CameraInfo topic: intrinsics for verification and the image size; '
        'empty = none')
    map_frame: str = setting('map', "frame_id of ~/candidates and ~/candidate_poses when neither the map nor "
                             "(slam mode) the first odometry message names one; fixed for the run")
    diagnostics_period_s: float = setting(1.0, 'period of /diagnostics messages', bounds=(0.01, 3600.0))
    shutdown_save_timeout_s: float = setting(
        8.0, 'at shutdown, wait at most this long for the map save, and a running index upgrade before it '
        '(launch escalates to SIGKILL)',
        bounds=(0.0, 3600.0))
    stale_input_s: float = setting(2.0, '/diagnostics warns when images or events stop for this long',
                                   bounds=(0.01, 3600.0))
    image_queue_depth: int = setting(10, 'image subscription depth (QoS overrides may change it too)',
                                     bounds=(1, 10000))
    event_queue_depth: int = setting(1000, 'event subscription depth: 1 s of 1 kHz packets',
                                     bounds=(1, 100000))
    base_frame: str = setting(
        '', 'robot base frame: with tf2_ros importable (a system ROS install) the camera mounting is looked up '
        'from tf (base_frame <- the images\' frame_id) and replaces camera_to_base_*; empty = the parameters')

    def __post_init__(self) -> None:
        if not self.image_topic or not self.event_topic:
            raise ConfigError('image_topic and event_topic must not be empty')
        check_ranges(self, ConfigError)

    @property
    def image_class(self) -> type:
        return CompressedImage if self.compressed or self.image_topic.endswith('/compressed') else Image


class VprNode(Node):
    """Loop-closure node; see the package README for topics and parameters."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('vpr_node', **kwargs)
        self.settings = declare_config(self, NodeConfig)
        event_class = event_message_class(self.settings.event_msg_type)
        self.pipeline = LoopClosurePipeline(declare_config(self, PipelineConfig),
                                            live_poses=bool(self.settings.odom_topic))
        self._log_notes([*startup_notes(self.pipeline, odometry=bool(self.settings.odom_topic)),
                         mounting_note(self.pipeline.config)])
        tf = tf2_buffer(self) if self.settings.base_frame else None
        self._tf_listener = tf[1] if tf else None  # kept: it fills the buffer while it lives
        self._tf_mounting = TfMounting(self.pipeline, self.settings.base_frame, tf[0] if tf else None,
                                       latest=rclpy.time.Time)
        note = self._tf_mounting.startup_note()
        if note:
            self._log_notes([note])
        self.pipeline.extractor.warm_up()
        self.add_on_set_parameters_callback(functools.partial(apply_parameter_changes, self.pipeline))
        self._candidates = self.create_publisher(PointCloud2, '~/candidates', 10)
        self._poses = self.create_publisher(PoseArray, '~/candidate_poses', 10)
        self._diagnostics = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._markers = self.create_publisher(MarkerArray, '~/markers', 10)
        self._pose = (self.create_publisher(PoseWithCovarianceStamped, '~/pose', 10)
                      if self.pipeline.config.map_mode == 'localize' else None)
        self._marker_id = 0  # worker thread only: one marker per query with a verified match
        # Saving a large map takes seconds: it runs on a thread of its own while the service
        # callback awaits it (_on_save_map), so the executor goes on serving the subscriptions;
        # the service's own exclusive group holds a second request until the first is answered.
        self.create_service(Trigger, '~/save_map', self._on_save_map,
                            callback_group=MutuallyExclusiveCallbackGroup())
        self._worker = self._start_worker()
        # Places known to be in save_map_path (loaded from it, or written by a save there): the
        # shutdown save tells from this what a failure would lose.
        self._places_at_save_path = len(self.pipeline.database) if self.pipeline.config.continues_saved_map else 0
        self.internal_errors = 0  # exceptions that are not the package's (bugs): counted, logged, survived
        self.results_before_frame = 0  # slam results not published: no odometry had named the frame yet
        self.worker_restarts = 0
        # Without a frame camera (event_frame_period_s > 0) event frames follow event time: no image topic.
        frames_from_images = self.pipeline.config.event_frame_period_s == 0
        self._health = HealthMonitor(['images', 'events'] if frames_from_images else ['events'],
                                     stale_input_s=self.settings.stale_input_s)
        settings = self.settings
        overrides = QoSOverridingOptions.with_default_policies()
        # Messages DDS reports lost (a lossy link). A full keep-last queue overwrites its oldest
        # message without a report (see bench/results/bench_executor.md): those are not counted here.
        self.dds_lost = LostMessages(('images', 'events'))
        # The input subscriptions, each with what handles one of its messages: _drain takes from them all.
        self._inputs: list[tuple[Any, Callable[[Any], None]]] = []
        self._inputs.append((self.create_subscription(
            event_class, settings.event_topic, self._on_events, sensor_qos(settings.event_queue_depth), raw=True,
            qos_overriding_options=overrides, event_callbacks=self._lost_counter('events')), self._add_events))
        if frames_from_images:
            self._inputs.append((self.create_subscription(
                settings.image_class, settings.image_topic, self._on_image, sensor_qos(settings.image_queue_depth),
                qos_overriding_options=overrides, event_callbacks=self._lost_counter('images')), self._add_image))
        if settings.odom_topic:
            self._inputs.append((self.create_subscription(
                Odometry, settings.odom_topic, self._on_odometry, sensor_qos(100),
                qos_overriding_options=overrides), self._add_odometry))
        if settings.camera_info_topic:
            self.create_subscription(CameraInfo, settings.camera_info_topic, self._on_camera_info, sensor_qos(10),
                                     qos_overriding_options=overrides)
        self._log_notes(verification_notes(self.pipeline, camera_info_topic=settings.camera_info_topic))
        self.create_timer(_POLL_PERIOD_S, self._poll)
        # On the steady clock: with use_sim_time and no /clock, a ROS-time timer never fires, and
        # /diagnostics is what has to say so.
        self.create_timer(settings.diagnostics_period_s, self._publish_diagnostics,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        config = self.pipeline.config
        self.get_logger().info(
            'vpr_node ready: ' + (f'frames on {settings.image_topic}, ' if frames_from_images else
                                  f'event frames every {config.event_frame_period_s:g} s (no image topic), ')
            + f'events ({settings.event_msg_type}) on '
            f'{settings.event_topic}; {config.map_mode} mode, {len(self.pipeline.database)} places, '
            f'network {self.pipeline.extractor.fingerprint[:12]} ({self.pipeline.extractor.optimization})')

    def _log_notes(self, notes: list[Note]) -> None:
        # One call site per severity: rclpy's logger refuses two severities from one line.
        logger = self.get_logger()
        for level, text in notes:
            if level >= logging.WARNING:
                logger.warning(text)
            else:
                logger.info(text)

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _clock_problems(self) -> tuple[list[str], str]:
        """The time source for /diagnostics, and the problem when sim time has no /clock yet."""
        if not self.get_parameter('use_sim_time').value:
            return [], 'system time'
        if self.get_clock().now().nanoseconds == 0:  # the ROS clock holds 0 until the first /clock message
            return ['use_sim_time is true but no /clock has arrived: node time stands at 0'], 'sim time, no /clock'
        return [], 'sim time (/clock)'

    def _lost_counter(self, role: str) -> SubscriptionEventCallbacks:
        def count(info: Any) -> None:
            self.dds_lost.report(role, info.total_count_change)
        return SubscriptionEventCallbacks(message_lost=count)

    def _start_worker(self) -> NewestKeyframeWorker:
        return NewestKeyframeWorker(self.pipeline.process, self._publish, self._on_query_error)

    def _ingest(self, role: str, topic: str, add: Callable[[], list[Keyframe]]) -> None:
        """Convert and add one message inside the pipeline's count; submit the keyframes it completed.

        Nothing a message does ends the node: the package's errors are bad input (a warning),
        anything else is a bug (an error with its type); both are counted and the message skipped.
        """
        self._health.note_input(role)
        try:
            with self.pipeline.ingestion.ingesting(role):
                keyframes = add()
        except Exception as err:
            rejected = getattr(self.pipeline.stats, f'rejected_{role}')
            if isinstance(err, FeFusionVprError):
                self.get_logger().warning(f'skipped a message on {topic} ({rejected} so far): {err}',
                                          throttle_duration_sec=_LOG_THROTTLE_S)
            else:
                self.internal_errors += 1
                self.get_logger().error(f'skipped a message on {topic} ({rejected} so far) after an internal '
                                        f'error {type(err).__name__}: {err}', throttle_duration_sec=_LOG_THROTTLE_S)
            return
        self._submit(keyframes)

    def _submit(self, keyframes: list[Keyframe]) -> None:
        for keyframe in keyframes:
            self._worker.submit(keyframe)

    def _on_image(self, msg: Any) -> None:
        self._add_image(msg)
        self._drain()

    def _on_events(self, data: bytes) -> None:
        self._add_events(data)
        self._drain()

    def _on_odometry(self, msg: Odometry) -> None:
        self._add_odometry(msg)
        self._drain()

    def _drain(self) -> None:
        """Take the messages queued on the input subscriptions, round-robin, for up to ``_DRAIN_BUDGET_S``.

        An rclpy executor costs a few hundred microseconds per message, about as much as
        decoding a packet of 5000 events (see bench/results/bench_executor.md). Taken here, a backlog pays
        it once per batch; round-robin, so events never starve the images; within the budget,
        so the timers get their turn. Each message is handled, counted and guarded as one the
        executor gave.
        """
        deadline = time.monotonic() + _DRAIN_BUDGET_S
        while time.monotonic() < deadline:
            taken = False
            for subscription, handle in self._inputs:
                try:
                    with subscription.handle:
                        message = subscription.handle.take_message(subscription.msg_type, subscription.raw)
                except InvalidHandle:
                    return  # shutting down: the subscription is gone
                except Exception as err:  # a message rclpy could not take (deserialize): skip the batch
                    self.internal_errors += 1
                    self.get_logger().error(f'taking a message on {subscription.topic_name} failed '
                                            f'({type(err).__name__}: {err})', throttle_duration_sec=_LOG_THROTTLE_S)
                    return
                if message is not None:
                    handle(message[0])
                    taken = True
            if not taken:
                return

    def _add_image(self, msg: Any) -> None:
        def add() -> list[Keyframe]:
            stamp_ns = stamp_to_ns(msg.header.stamp, f'{self.settings.image_topic} header.stamp')  # before decoding
            if not self._tf_mounting.resolved:
                note = self._tf_mounting.image_frame(msg.header.frame_id)
                if note:
                    self._log_notes([note])
            gray = message_to_gray(msg, max_pixels=self.pipeline.config.max_image_pixels)
            return self.pipeline.ingestion.add_image(gray, stamp_ns, now_ns=self._now_ns())
        self._ingest('images', self.settings.image_topic, add)

    def _add_events(self, data: bytes) -> None:
        def add() -> list[Keyframe]:
            return self.pipeline.ingestion.add_events(data, self.settings.event_msg_type, 'cdr', now_ns=self._now_ns())
        self._ingest('events', self.settings.event_topic, add)

    def _add_odometry(self, msg: Odometry) -> None:
        def add() -> list[Keyframe]:
            pose = pose_message_to_pose(msg)
            self.pipeline.note_positions_frame(pose.frame_id)  # place positions are odometry positions
            return self.pipeline.ingestion.add_pose(pose.stamp_ns, pose.position, pose.orientation)
        self._ingest('odometry', self.settings.odom_topic, add)

    def _on_camera_info(self, msg: CameraInfo) -> None:
        def add() -> list[Keyframe]:
            change = self.pipeline.apply_camera_info(msg)
            if change:  # each unusable calibration once, as a warning (/diagnostics keeps saying it)
                level = logging.WARNING if self.pipeline.intrinsics_problem else logging.INFO
                self._log_notes([(level, f'CameraInfo on {self.settings.camera_info_topic}: {change}')])
            return []
        self._ingest('camera_info', self.settings.camera_info_topic, add)

    def _poll(self) -> None:
        try:
            self._submit(self.pipeline.ingestion.poll(self._now_ns()))
        except Exception as err:
            self.internal_errors += 1
            self.get_logger().error(f'polling for keyframes failed ({type(err).__name__}: {err})',
                                    throttle_duration_sec=_LOG_THROTTLE_S)

    def _publish(self, result: LoopClosureResult) -> None:
        """Worker thread: publish one answer; a failure is counted, as no counter of the pipeline's sees it.

        The query itself succeeded (``queries`` counted it), so an answer that cannot be
        published is the node's bug, whatever its type: an internal error.
        """
        try:
            self._publish_answer(result)
        except Exception as err:
            self.internal_errors += 1
            self.get_logger().error(f'the answer to the keyframe at {result.stamp_ns} ns was not published '
                                    f'({type(err).__name__}: {err})', throttle_duration_sec=_LOG_THROTTLE_S)

    def _publish_answer(self, result: LoopClosureResult) -> None:
        """One candidates cloud and one pose array (its rows with a position); the pose and markers where they apply."""
        if not self.context.ok():
            return  # shutting down: publishers are gone
        frame = self.pipeline.positions_frame(self.settings.map_frame, odometry_expected=bool(self.settings.odom_topic))
        if frame is None:  # a slam run before its first odometry message: no frame to name yet
            self.results_before_frame += 1
            return
        candidates = result.candidates
        cloud = fill_candidate_pointcloud(PointCloud2(), result.candidate_rows(), PointField)
        cloud.header.stamp = rclpy.time.Time(nanoseconds=result.stamp_ns).to_msg()
        cloud.header.frame_id = frame
        poses = fill_candidate_pose_array(PoseArray(header=cloud.header), Pose, [c.position for c in candidates],
                                          [c.orientation for c in candidates])
        self._candidates.publish(cloud)
        self._poses.publish(poses)
        if self._pose is not None:
            estimate = self.pipeline.pose_estimate(result)
            if estimate is not None:
                self._pose.publish(fill_pose_with_covariance(PoseWithCovarianceStamped(header=cloud.header),
                                                             estimate.position, estimate.orientation,
                                                             estimate.covariance))
        matched = [c.position for c in candidates if c.verified and c.position is not None]
        if matched and result.position is not None:
            marker = fill_loop_closure_marker(Marker(header=cloud.header), Point, result.position, matched,
                                              marker_id=self._marker_id)
            self._marker_id += 1
            self._markers.publish(MarkerArray(markers=[marker]))

    def _on_query_error(self, err: Exception) -> None:
        # The pipeline counted the failure (failed_queries); a bug is an internal error as well.
        if isinstance(err, FeFusionVprError):
            self.get_logger().warning(f'keyframe skipped: {err}', throttle_duration_sec=_LOG_THROTTLE_S)
        else:
            self.internal_errors += 1
            self.get_logger().error(f'keyframe skipped after an internal error {type(err).__name__}: {err}',
                                    throttle_duration_sec=_LOG_THROTTLE_S)

    def _publish_diagnostics(self) -> None:
        try:
            self._diagnostics.publish(self._diagnostic_array())
        except Exception as err:
            self.internal_errors += 1
            self.get_logger().error(f'diagnostics failed ({type(err).__name__}: {err})',
                                    throttle_duration_sec=_LOG_THROTTLE_S)

    def _diagnostic_array(self) -> DiagnosticArray:
        """The pipeline's health as one status; a dead keyframe worker is restarted first (ERROR)."""
        worker_restarted = False
        if not self._worker.alive:
            self.get_logger().error('the keyframe worker thread had died: restarted')
            self._worker = self._start_worker()
            self.worker_restarts += 1
            worker_restarted = True
        settings = self.settings
        counters = CallerCounters(dropped_keyframes=self._worker.dropped, internal_errors=self.internal_errors,
                                  dds_lost=dict(self.dds_lost.lost),
                                  dds_lost_reports_ignored=self.dds_lost.ignored_reports,
                                  worker_restarts=self.worker_restarts, worker_restarted=worker_restarted,
                                  results_before_frame=self.results_before_frame)
        clock_problems, time_source = self._clock_problems()
        health = self._health.check(self.pipeline, counters, problems=clock_problems, context={
            'image_topic': settings.image_topic, 'event_topic': settings.event_topic,
            'odom_topic': settings.odom_topic, 'time_source': time_source,
            'camera_to_base_source': self._tf_mounting.state})
        status = DiagnosticStatus(level=_DIAGNOSTIC_LEVELS[health.level],
                                  name=f'{self.get_fully_qualified_name()}: loop closure',
                                  message=health.message, hardware_id=settings.image_topic,
                                  values=[KeyValue(key=key, value=value) for key, value in health.values.items()])
        return DiagnosticArray(header=Header(stamp=self.get_clock().now().to_msg()), status=[status])

    async def _on_save_map(self, _: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """Save on a thread of its own and answer when it is done; the executor serves the rest meanwhile."""
        saved = Future()

        def save() -> None:
            places = len(self.pipeline.database)  # at least these are in the version written
            try:
                saved.set_result(str(self.pipeline.save_map()))
                self._places_at_save_path = places
            except Exception as err:  # reported in the response below
                saved.set_exception(err)

        try:
            threading.Thread(target=save, name='save-map', daemon=True).start()
            response.message = await saved
            response.success = True
        except Exception as err:  # a service callback must not end the executor either
            response.success = False
            response.message = str(err) if isinstance(err, FeFusionVprError) else f'{type(err).__name__}: {err}'
        return response

    def close(self) -> bool:
        """Stop the worker; save the map when save_map_path is set (slam mode), within a bounded time.

        Returns False when places are not saved: the save failed or did not finish while the
        map held places that ``save_map_path`` does not (the log line says how many).
        A launch system escalates to SIGKILL a few seconds after SIGINT: a save still running
        after ``shutdown_save_timeout_s`` is left to finish in the background and reported;
        the save is atomic, so being killed then leaves the previously saved version intact.
        Signals that arrive meanwhile do not interrupt it (:func:`main`). A background
        index upgrade that runs is waited for first, for at most half of that time.
        """
        self._worker.stop()
        budget_s = self.settings.shutdown_save_timeout_s
        if self.pipeline.index_upgrade_running:  # at most half the budget: the save gets the rest
            self.get_logger().info(f'waiting up to {budget_s / 2:g} s for the background index upgrade to finish')
            if not self.pipeline.wait_for_index_upgrade(budget_s / 2):
                self.get_logger().warning('the background index upgrade is still running: the map is saved with '
                                          f'its {self.pipeline.database.index_spec.kind} index')
            budget_s /= 2
        target = self.pipeline.config.save_map_path
        if not target:
            return True
        places = len(self.pipeline.database)  # the worker has stopped: no place is added from here on
        self.get_logger().info(f'saving {places} places to {target} before exiting')
        outcome: list[object] = []

        def save() -> None:
            try:
                outcome.append(self.pipeline.save_map())
            except Exception as err:
                outcome.append(err)

        saver = threading.Thread(target=save, name='shutdown-save', daemon=True)
        saver.start()
        saver.join(budget_s)
        if outcome and not isinstance(outcome[0], Exception):
            self.get_logger().info(f'saved {places} places to {outcome[0]}')
            return True
        unsaved = places - self._places_at_save_path
        lost = (f'{unsaved} of its {places} places are not saved' if unsaved > 0
                else f'nothing is lost: all {places} places are in the version there')
        if not outcome:
            self.get_logger().error(f'the map save to {target} did not finish within '
                                    f'{self.settings.shutdown_save_timeout_s:g} s (shutdown_save_timeout_s); '
                                    f'the last complete version there stays; {lost}')
        else:
            self.get_logger().error(f'could not save the map to {target} on shutdown ({outcome[0]}); {lost}')
        return unsaved <= 0


def _interrupt(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt


def _keep_saving(signum: int, _frame: object) -> None:
    """A signal during shutdown (``ros2 launch`` sends SIGINT, then SIGTERM): logged, not obeyed.

    Raising here would abandon the map save half-way (a KeyboardInterrupt inside
    :meth:`VprNode.close`); the save is already bounded by ``shutdown_save_timeout_s``.
    """
    rclpy.logging.get_logger('vpr_node').warning(
        f'{signal.Signals(signum).name} during shutdown: the map save goes on (bounded by shutdown_save_timeout_s)')


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run fe_fusion_vpr_ros vpr_node``; returns the exit code.

    0: stopped cleanly; 1: could not start; :data:`EXIT_MAP_NOT_SAVED`: the shutdown save
    failed or ran out of time and places were not saved.
    """
    # Jazzy's rclpy.init() is not a context manager yet (it is from Kilted on). rclpy's own
    # signal handlers would close the context at Ctrl-C, before the shutdown save could log
    # (to /rosout too): SIGINT and SIGTERM end spin() instead, and the context closes last.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    # SIGINT explicitly too: a process started in the background by a shell inherits SIGINT
    # ignored, and Python then installs no handler of its own (rclpy's default handlers would).
    signal.signal(signal.SIGINT, _interrupt)
    signal.signal(signal.SIGTERM, _interrupt)
    # An executor of our own, shut down before the context: rclpy's global one is destroyed at
    # interpreter exit, after the context, which can crash the process on Ctrl-C.
    # Single-threaded: it keeps up with more event packets than a multi-threaded one (see
    # bench/results/bench_executor.md); the map save has a thread of its own (_on_save_map).
    executor = SingleThreadedExecutor()
    node = None
    code = 0
    try:
        node = VprNode()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass  # Ctrl-C / SIGTERM is the normal way to stop a node
    except FeFusionVprError as err:
        rclpy.logging.get_logger('vpr_node').fatal(f'cannot start: {err}')
        code = 1
    finally:
        # From here on a signal must not interrupt the shutdown save (see _keep_saving).
        signal.signal(signal.SIGINT, _keep_saving)
        signal.signal(signal.SIGTERM, _keep_saving)
        if node is not None:
            if not node.close():
                code = EXIT_MAP_NOT_SAVED
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()
    if node is not None and node.pipeline.index_upgrade_running:
        # Interpreter shutdown would end the rebuild's daemon thread when it leaves FAISS, through
        # C++ frames that cannot unwind (the probe saw SIGABRT): leave without it, output flushed.
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code


if __name__ == '__main__':
    sys.exit(main())
