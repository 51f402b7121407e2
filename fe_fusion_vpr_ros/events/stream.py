"""One camera's frames and events -> (event frame, intensity frame) pairs, live or from a bag.

The live pipeline and the offline bag tools ingest a camera the same way, through this
class: event messages are decoded (message objects or raw bag bytes), mapped to ROS time,
and buffered in an :class:`EventFrameBuilder` created at the first image (whose size is the
sensor size); images wait, in a bounded store, for their event frame. :class:`PoseHistory`
gives each frame the nearest ground-truth or odometry pose.
"""

from __future__ import annotations

import bisect
from typing import Any

import numpy as np

from fe_fusion_vpr_ros.events.builder import EventFrameBuilder
from fe_fusion_vpr_ros.events.config import EventFrame, FrameBuilderConfig
from msg_adapters import EventStreamDecoder, SensorToRosTime

__all__ = ['CameraStream', 'PoseHistory']

_NS = 1_000_000_000
Pose = tuple[tuple[float, float, float], tuple[float, float, float, float]]  # position, quaternion x, y, z, w


class CameraStream:
    """Decode, time-align and pair one camera's events with its images."""

    def __init__(self, *, window_mode: str = 'interval', fixed_window_ns: int = 25_000_000,
                 max_latency_ns: int = 50_000_000, max_waiting_images: int = 300) -> None:
        self.decoder, self.to_ros = EventStreamDecoder(), SensorToRosTime()
        self.builder: EventFrameBuilder | None = None
        self._window_mode, self._fixed_window_ns, self._max_latency_ns = window_mode, fixed_window_ns, max_latency_ns
        self._max_waiting_images = max_waiting_images  # the builder keeps at most 256 waiting stamps
        self._images: dict[int, np.ndarray] = {}

    @property
    def sensor_size(self) -> tuple[int, int] | None:
        """(height, width) fixed by the first image, None before it."""
        return None if self.builder is None else (self.builder.config.height, self.builder.config.width)

    def add_event_message(self, msg: Any) -> np.ndarray:
        """Ingest an event message object (rclpy or rosbags); returns its events in ROS time."""
        return self._add_events(self.decoder.decode(msg))

    def add_serialized_events(self, data: Any, msgtype: str, serialization: str) -> np.ndarray:
        """Ingest raw event message bytes from a bag; returns its events in ROS time."""
        return self._add_events(self.decoder.decode_serialized(data, msgtype, serialization=serialization))

    def _add_events(self, sensor_time_events: np.ndarray) -> np.ndarray:
        events = self.to_ros.to_ros(sensor_time_events, self.decoder.last_header)
        if self.builder is not None:  # events before the first image belong to no frame
            self.builder.add_events(events)
        return events

    def add_image(self, gray: np.ndarray, stamp_ns: int, now_ns: int) -> None:
        """Queue a grayscale frame (sensor size) for its event frame; ``now_ns`` is the caller's clock."""
        if self.builder is None:
            height, width = gray.shape
            self.builder = EventFrameBuilder(FrameBuilderConfig(
                width=width, height=height, window_mode=self._window_mode, fixed_window_ns=self._fixed_window_ns,
                max_window_ns=max(_NS, self._fixed_window_ns), max_latency_ns=self._max_latency_ns))
            self.decoder.width, self.decoder.height = width, height  # bounds for point-cloud events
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


class PoseHistory:
    """The last ``max_poses`` poses by stamp, for nearest-stamp lookup (any arrival order)."""

    def __init__(self, max_poses: int = 512) -> None:
        self._max_poses = max_poses
        self._stamps: list[int] = []
        self._poses: list[Pose] = []

    def __len__(self) -> int:
        return len(self._stamps)

    @property
    def newest_ns(self) -> int | None:
        return self._stamps[-1] if self._stamps else None

    def add(self, stamp_ns: int, position: tuple[float, float, float],
            orientation: tuple[float, float, float, float]) -> None:
        index = bisect.bisect(self._stamps, stamp_ns)
        self._stamps.insert(index, stamp_ns)
        self._poses.insert(index, (position, orientation))
        if len(self._stamps) > self._max_poses:
            del self._stamps[0], self._poses[0]

    def nearest(self, stamp_ns: int, max_gap_ns: float) -> Pose | None:
        """The pose nearest in time to ``stamp_ns``, or None when none is within ``max_gap_ns``."""
        index = bisect.bisect(self._stamps, stamp_ns)
        best = min((i for i in (index - 1, index) if 0 <= i < len(self._stamps)),
                   key=lambda i: abs(self._stamps[i] - stamp_ns), default=None)
        if best is None or abs(self._stamps[best] - stamp_ns) > max_gap_ns:
            return None
        return self._poses[best]
