"""Messages -> keyframes: the one ingestion path of the live node and every offline tool.

:class:`KeyframeIngestion` pairs images with their event frames (a
:class:`~fe_fusion_vpr_ros.events.CameraStream`), gives each frame a position (one
position source: a live :class:`~fe_fusion_vpr_ros.positions.PositionHistory` fed with
:meth:`~KeyframeIngestion.add_pose`, or a whole recording's
:class:`~fe_fusion_vpr_ros.positions.PositionTrack` from a GPS file) and applies the one
selection rule: one keyframe per ``keyframe_interval_s`` of image time, and per
``min_travel_m`` when the position is known. ``vpr_node`` drives it with DDS messages
and its clock; the bag tools drive it with bag records and their log time, so a map
built offline and the map the node builds live from the same recording hold the same
places.

With a live position source, a ready frame waits for the position to be known: until a
pose at or after its stamp has arrived, or until images ``max_pose_gap_s`` newer have
(then the pose is what the rule gives, possibly none). Poses are interpolated between
the two fixes around the stamp (:mod:`fe_fusion_vpr_ros.positions`).
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Iterator
from typing import Any

import numpy as np

from fe_fusion_vpr_ros.events import CameraStream, EventFrame
from fe_fusion_vpr_ros.pipeline.config import PipelineConfig
from fe_fusion_vpr_ros.pipeline.errors import PipelineError
from fe_fusion_vpr_ros.pipeline.keyframes import IngestionStats, Keyframe
from fe_fusion_vpr_ros.positions import PositionHistory, PositionTrack
from msg_adapters import NS_PER_S
from msg_adapters.counters import Counters
from msg_adapters.registry import lookup

__all__ = ['RESOLUTION_CONFIRMATIONS', 'KeyframeIngestion']

_POSE_HISTORY = 4096  # poses kept for lookup: 40 s of 100 Hz odometry, over an hour of 1 Hz GPS
_MAX_PERIODS_BEHIND = 1000  # event time jumped this many frame periods ahead: restart the frame clock
#: Consecutive images of a new size after which the stream follows the resolution change.
RESOLUTION_CONFIRMATIONS = 3
_ROLES = {'images': 'images', 'events': 'event_messages', 'odometry': 'odometry',  # role -> counter
          'camera_info': 'camera_infos'}


class KeyframeIngestion:
    """Pair, position and select keyframes; see the module docstring."""

    def __init__(self, config: PipelineConfig, *, track: PositionTrack | None = None,
                 live_poses: bool = False) -> None:
        self._config = config
        self._stream = CameraStream(window_mode=config.window_mode,
                                    fixed_window_ns=round(config.fixed_window_s * NS_PER_S),
                                    max_latency_ns=round(config.max_latency_s * NS_PER_S),
                                    restart_threshold_ns=round(config.restart_threshold_s * NS_PER_S))
        self._track = track
        self._history = PositionHistory(_POSE_HISTORY)
        self._live_poses = live_poses and track is None
        self._waiting: list[tuple[EventFrame, np.ndarray]] = []  # ready frames waiting for their pose
        self._newest_image_ns: int | None = None
        self._last_keyframe: tuple[int, np.ndarray | None] | None = None  # stamp, position
        self._counts = Counters(IngestionStats)
        self._frame_period_ns = round(config.event_frame_period_s * NS_PER_S)
        self._next_frame_ns: int | None = None
        self._blank: np.ndarray | None = None
        self._other_size: tuple[int, ...] | None = None  # a size differing from the stream's, and how often in a row
        self._other_size_count = 0
        self._camera_size: tuple[int, int] | None = None  # (height, width) from CameraInfo, when given
        self._gps_offset_ns = 0

    @property
    def config(self) -> PipelineConfig:
        return self._config

    def reconfigure(self, config: PipelineConfig) -> None:
        """Use new (dynamic) selection settings from the next frame on."""
        self._config = config

    def set_track(self, track: PositionTrack | None) -> None:
        """Take positions from a whole recording's track (GPS files) instead of live poses."""
        self._track = track
        self._live_poses = self._live_poses and track is None

    @property
    def gps_offset_ns(self) -> int:
        """Added to the position source's stamps to put them on the image clock (a GPS logger's offset)."""
        return self._gps_offset_ns

    def set_gps_offset(self, offset_ns: int) -> None:
        """A GPS logger's clock offset (ns) for the frames from now on: fix stamp + offset = image time.

        Applied where positions are matched to frames, so one track (the GPS files of
        several bags) serves bags with different offsets.
        """
        self._gps_offset_ns = int(offset_ns)

    @property
    def track(self) -> PositionTrack | None:
        """The recording's position track (GPS files), None with a live source or none."""
        return self._track

    @property
    def sensor_size(self) -> tuple[int, int] | None:
        return self._stream.sensor_size

    def set_camera_size(self, width: int, height: int) -> bool:
        """The image size the camera declares (``sensor_msgs/CameraInfo``); True when it changed.

        A declared size wins over the run-of-images rule: from now on images of any other
        size are rejected (counted) at once, and events are bounded by this size. A new
        declared size is a real resolution change, followed at once.
        """
        if not all(isinstance(v, int | np.integer) and not isinstance(v, bool) for v in (width, height)):
            msg = f'camera size: expected integer width and height, got {width!r} x {height!r}'
            raise PipelineError(msg)
        size = (int(height), int(width))
        if not (0 < size[0] * size[1] <= self._config.max_image_pixels):
            msg = (f'camera size {width}x{height}: expected positive sides and at most max_image_pixels '
                   f'({self._config.max_image_pixels}) pixels')
            raise PipelineError(msg)
        if size == self._camera_size:
            return False
        self._camera_size = size
        if self._stream.sensor_size not in (None, size):
            self._change_resolution()
        if self._stream.sensor_size is None:
            self._stream.open(*size)
        self._other_size, self._other_size_count = None, 0
        return True

    @property
    def stream_counters(self) -> dict[str, int]:
        """The event stream's and frame builder's own counters (what was dropped, and why)."""
        events = self._stream.events.stats
        counters = {f'decoder_{k}': v for k, v in dataclasses.asdict(events.decoder).items()}
        counters['time_reanchors'] = events.reanchors
        if self._stream.builder is not None:
            counters.update({f'frames_{k}': v for k, v in dataclasses.asdict(self._stream.builder.stats).items()})
        return counters

    @property
    def stats(self) -> IngestionStats:
        builder = self._stream.builder.stats if self._stream.builder is not None else None
        return self._counts.snapshot(frames=builder.frames if builder else 0,
                                     incomplete_frames=builder.incomplete_frames if builder else 0)

    @contextlib.contextmanager
    def ingesting(self, role: str) -> Iterator[None]:
        """Count one input message of ``role`` (``images``, ``events`` or ``odometry``).

        The caller converts the message (:mod:`msg_adapters`) and calls ``add_*`` inside
        this block, so a message that fails either step (with any exception: a bug must not
        hide as a silent loss either) is counted as rejected and the error re-raised, and one
        that passes as accepted: one set of counters for both.
        """
        lookup(_ROLES, role, what='input role', error=PipelineError)
        try:
            yield
        except Exception:
            self._counts.add(f'rejected_{role}')
            raise
        self._counts.add(_ROLES[role])

    def add_events(self, data: Any, msgtype: str, serialization: str = 'cdr', *, now_ns: int) -> list[Keyframe]:
        """One raw event message (any type of the event registry); returns keyframes now ready.

        Events before the first image are decoded (so codec state and counters stay right)
        but belong to no frame.
        """
        if self._frame_period_ns and self._stream.builder is None and self._config.sensor_width:
            self._stream.open(self._config.sensor_height, self._config.sensor_width)  # this message counts too
        decoded = self._stream.add_events(data, msgtype, serialization)
        self._counts.add('events', decoded.events.size)
        if self._frame_period_ns:
            self._frames_on_period(decoded.header.width, decoded.header.height, decoded.events, now_ns)
        return self.poll(now_ns)

    def _frames_on_period(self, width: int, height: int, events: np.ndarray, now_ns: int) -> None:
        """Event cameras without frames: a frame stamp at every period boundary the events passed."""
        if self._blank is None:
            width, height = self._config.sensor_width or width, self._config.sensor_height or height
            if not width or not height:
                msg = ('event frames on a period need the sensor size: these event messages do not carry it; '
                       'set sensor_width and sensor_height')
                raise PipelineError(msg)
            self._blank = np.zeros((height, width), dtype=np.float32)  # what the frame encoder would get
        if events.size == 0:
            return
        newest, period = int(events['t'].max()), self._frame_period_ns
        if self._next_frame_ns is None or newest - self._next_frame_ns > _MAX_PERIODS_BEHIND * period:
            self._next_frame_ns = (newest // period + 1) * period  # a start, or a jump: frames from here
        while self._next_frame_ns <= newest:
            self._stream.add_image(self._blank, self._next_frame_ns, now_ns=now_ns)
            self._next_frame_ns += period

    def add_image(self, gray: np.ndarray, stamp_ns: int, *, now_ns: int) -> list[Keyframe]:
        """A grayscale frame in [0, 1] (``msg_adapters.message_to_gray``); returns keyframes now ready."""
        expected = self._stream.sensor_size
        if self._camera_size is not None and gray.shape != self._camera_size:
            msg = (f'image of {gray.shape[1]}x{gray.shape[0]} pixels; the camera info declares '
                   f'{self._camera_size[1]}x{self._camera_size[0]}')
            raise PipelineError(msg)
        if expected is not None and gray.shape != expected:
            # One odd frame (or a hostile first one) must not lock the stream: a size seen in
            # RESOLUTION_CONFIRMATIONS consecutive images is a real resolution change, followed.
            self._other_size_count = self._other_size_count + 1 if gray.shape == self._other_size else 1
            self._other_size = gray.shape
            if self._other_size_count < RESOLUTION_CONFIRMATIONS:
                msg = (f'image of {gray.shape[1]}x{gray.shape[0]} pixels; this stream is {expected[1]}x{expected[0]} '
                       f'(a size seen in {RESOLUTION_CONFIRMATIONS} consecutive images replaces it)')
                raise PipelineError(msg)
            self._change_resolution()
        self._other_size, self._other_size_count = None, 0
        self._stream.add_image(gray, stamp_ns, now_ns=now_ns)
        self._newest_image_ns = max(stamp_ns, self._newest_image_ns or stamp_ns)
        return self.poll(now_ns)

    def _change_resolution(self) -> None:
        """Forget the sensor size and the frames waiting for a pose; the next size opens the stream."""
        self._stream.change_sensor()
        self._waiting.clear()
        self._counts.add('resolution_changes')

    def add_pose(self, stamp_ns: int, position: tuple[float, float, float],
                 orientation: tuple[float, float, float, float] | None) -> list[Keyframe]:
        """A metric pose (odometry, or a GPS fix in the map's ENU frame); returns keyframes now ready."""
        values = np.asarray(position, dtype=np.float64)
        if values.shape != (3,) or not np.isfinite(values).all() or (
                orientation is not None and not np.isfinite(orientation).all()):
            msg = f'pose at {stamp_ns} ns has non-finite or missing values: {position}, {orientation}'
            raise PipelineError(msg)
        self._history.add(stamp_ns, position, orientation)
        return self._release(final=False)

    def poll(self, now_ns: int) -> list[Keyframe]:
        """Keyframes whose event frames (and poses) are ready at ``now_ns``, oldest first."""
        self._waiting.extend(self._stream.poll(now_ns))
        return self._release(final=False)

    def flush(self) -> list[Keyframe]:
        """Every waiting keyframe now (the end of a recording)."""
        self._waiting.extend(self._stream.flush())
        return self._release(final=True)

    def _release(self, *, final: bool) -> list[Keyframe]:
        keyframes = []
        gap_ns = self._config.max_pose_gap_s * NS_PER_S
        while self._waiting:
            frame = self._waiting[0][0]
            newest_pose = self._history.newest_ns
            pose_known = (final or not self._live_poses
                          or (newest_pose is not None and newest_pose >= frame.stamp_ns - self._gps_offset_ns)
                          or (self._newest_image_ns or 0) > frame.stamp_ns + gap_ns)
            if not pose_known:
                break
            frame, gray = self._waiting.pop(0)
            if (keyframe := self._select(frame, gray, gap_ns)) is not None:
                keyframes.append(keyframe)
        return keyframes

    def _select(self, frame: EventFrame, gray: np.ndarray, gap_ns: float) -> Keyframe | None:
        source = self._track if self._track is not None else self._history
        pose = source.at(frame.stamp_ns - self._gps_offset_ns, gap_ns)  # the fix clock's time of this frame
        position = np.asarray(pose[0]) if pose else None
        if self._last_keyframe is not None:
            last_stamp, last_position = self._last_keyframe
            if last_stamp <= frame.stamp_ns < last_stamp + round(self._config.keyframe_interval_s * NS_PER_S):
                return None  # (a stamp before the last keyframe is a restart: accept it)
            if (self._config.min_travel_m > 0 and position is not None and last_position is not None
                    and np.linalg.norm(position - last_position) < self._config.min_travel_m):
                return None
        self._last_keyframe = (frame.stamp_ns, position)
        self._counts.add('keyframes')
        self._counts.add('keyframes_without_position', int(pose is None))
        return Keyframe(frame.stamp_ns, gray, frame, pose[0] if pose else None, pose[1] if pose else None)
