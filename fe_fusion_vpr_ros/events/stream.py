"""One camera's frames and events -> (event frame, intensity frame) pairs, live or from a bag.

The live pipeline and the offline bag tools ingest a camera the same way, through
:class:`CameraStream`. Its :class:`EventStream` owns everything about the event topic:
the decoder (message type and encoding dispatch), the sensor-to-ROS time policy, the one
restart rule (a jump back in time by more than ``restart_threshold_ns`` restarts the
decoder, re-anchors the time policy and resets the frame builder) and the sensor
geometry that bounds event coordinates. Event messages arrive as raw serialized bytes
(a bag record, or an rclpy ``raw=True`` subscription), so both paths are byte-identical.
The :class:`EventFrameBuilder` is created at the first image (whose size is the sensor
size); images wait, in a bounded store, for their event frame. Poses are not the
stream's: the keyframe ingestion (:mod:`fe_fusion_vpr_ros.pipeline.ingestion`) interpolates
each frame's ground-truth or odometry pose from a
:class:`~fe_fusion_vpr_ros.positions.PositionHistory` (live) or a
:class:`~fe_fusion_vpr_ros.positions.PositionTrack` (a whole recording).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from fe_fusion_vpr_ros.events.builder import EventFrameBuilder
from fe_fusion_vpr_ros.events.config import EventFrame, FrameBuilderConfig
from msg_adapters import NS_PER_S, DecodedMessage, DecoderStats, EventStreamDecoder, SensorToRosTime
from msg_adapters.events import DEFAULT_RESTART_THRESHOLD_NS

__all__ = ['CameraStream', 'EventStream', 'EventStreamStats']

@dataclass(frozen=True)
class EventStreamStats:
    """The decoder's counters and how often the time policy re-anchored."""

    decoder: DecoderStats
    reanchors: int


class EventStream:
    """One event topic: decoder, time policy, restart rule and sensor geometry in one object."""

    def __init__(self, *, restart_threshold_ns: int = DEFAULT_RESTART_THRESHOLD_NS) -> None:
        self.restart_threshold_ns = restart_threshold_ns
        self._decoder = EventStreamDecoder(restart_threshold_ns=restart_threshold_ns)
        self._to_ros = SensorToRosTime(reanchor_threshold_ns=restart_threshold_ns)
        self.sensor_size: tuple[int, int] | None = None  # (height, width)

    def set_sensor_size(self, height: int, width: int) -> None:
        """Bound every later event by the sensor: events outside it are counted and dropped."""
        self.sensor_size = (height, width)
        self._decoder.set_sensor_size(width, height)

    @property
    def stats(self) -> EventStreamStats:
        return EventStreamStats(self._decoder.stats, self._to_ros.reanchors)

    def decode(self, data: Any, msgtype: str, serialization: str = 'cdr') -> DecodedMessage:
        """Decode raw message bytes (``'cdr'`` or ``'ros1'``); the events come back in ROS time."""
        decoded = self._decoder.decode_serialized(data, msgtype, serialization=serialization)
        return dataclasses.replace(decoded, events=self._to_ros.to_ros(decoded))


class CameraStream:
    """Decode, time-align and pair one camera's events with its images."""

    def __init__(self, *, window_mode: str = 'interval', fixed_window_ns: int = 25_000_000,
                 max_latency_ns: int = 50_000_000, restart_threshold_ns: int = DEFAULT_RESTART_THRESHOLD_NS,
                 max_waiting_images: int = 300) -> None:
        self.events = EventStream(restart_threshold_ns=restart_threshold_ns)
        self.builder: EventFrameBuilder | None = None
        self._window_mode, self._fixed_window_ns, self._max_latency_ns = window_mode, fixed_window_ns, max_latency_ns
        self._max_waiting_images = max_waiting_images  # the builder keeps at most 256 waiting stamps
        self._images: dict[int, np.ndarray] = {}

    @property
    def sensor_size(self) -> tuple[int, int] | None:
        """(height, width) fixed by the first image, None before it."""
        return self.events.sensor_size

    def add_events(self, data: Any, msgtype: str, serialization: str = 'cdr') -> DecodedMessage:
        """Ingest one raw event message; returns it decoded, its events in ROS time."""
        decoded = self.events.decode(data, msgtype, serialization)
        if self.builder is not None:  # events before the first image belong to no frame
            self.builder.add_events(decoded.events)
        return decoded

    def change_sensor(self) -> None:
        """Forget the sensor size, the frame builder and waiting images: the next image sets a new size."""
        self.builder = None
        self._images.clear()
        self.events.set_sensor_size(0, 0)
        self.events.sensor_size = None

    def open(self, height: int, width: int) -> None:
        """Fix the sensor size and start the frame builder (the first image does it when not called)."""
        self.builder = EventFrameBuilder(FrameBuilderConfig(
            width=width, height=height, window_mode=self._window_mode, fixed_window_ns=self._fixed_window_ns,
            max_window_ns=max(NS_PER_S, self._fixed_window_ns), max_latency_ns=self._max_latency_ns,
            clock_jump_ns=self.events.restart_threshold_ns))
        self.events.set_sensor_size(height, width)

    def add_image(self, gray: np.ndarray, stamp_ns: int, now_ns: int) -> None:
        """Queue a grayscale frame (sensor size) for its event frame; ``now_ns`` is the caller's clock."""
        if self.builder is None:
            self.open(*gray.shape)
        if len(self._images) >= self._max_waiting_images:
            self._images.pop(min(self._images))
        self._images[stamp_ns] = gray
        self.builder.add_image(stamp_ns, now_ns=now_ns)

    def poll(self, now_ns: int) -> list[tuple[EventFrame, np.ndarray]]:
        """(event frame, gray) pairs ready at ``now_ns``, oldest first."""
        return self._pair(self.builder.poll(now_ns)) if self.builder is not None else []

    def flush(self) -> list[tuple[EventFrame, np.ndarray]]:
        """Every waiting pair now (end of a bag)."""
        return self._pair(self.builder.flush()) if self.builder is not None else []

    def _pair(self, frames: list[EventFrame]) -> list[tuple[EventFrame, np.ndarray]]:
        pairs = []
        for frame in frames:
            gray = self._images.pop(frame.stamp_ns, None)
            for stamp in [s for s in self._images if s < frame.stamp_ns]:
                del self._images[stamp]  # never to be emitted (late, or reset by the builder)
            if gray is not None:
                pairs.append((frame, gray))
        return pairs
