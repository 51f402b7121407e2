"""Live loop closure, ROS-free: messages in, ranked candidate places out.

:class:`LoopClosurePipeline` is everything ``vpr_node`` does, behind calls a test makes
without DDS. Ingestion is the offline path's (:mod:`fe_fusion_vpr_ros.bag.samples`): both
feed a :class:`~fe_fusion_vpr_ros.events.CameraStream` (decoder, time policy, event-frame
builder, waiting images) and look poses up in a :class:`~fe_fusion_vpr_ros.events.PoseHistory`;
:meth:`~LoopClosurePipeline.poll` with the caller's clock returns (frame, event
frame) pairs selected as keyframes (one per ``keyframe_interval_s``, and per
``min_travel_m`` when odometry gives positions). :meth:`~LoopClosurePipeline.process` then
preprocesses, describes, searches the map with a temporal exclusion window (so the frames
just before a query never fill the top k) and, in ``slam`` mode, adds the keyframe.

Threads: ingestion runs on one thread (the executor's), processing on another
(:class:`NewestKeyframeWorker`, a slot of one that keeps the newest keyframe, so a slow
network drops keyframes instead of delaying the subscriptions). Each counter has a single
writer; the place database has its own readers-writer lock for save-while-adding.
"""

from __future__ import annotations

import contextlib
import dataclasses
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fe_fusion_vpr_ros.database import IndexSpec, Place, PlaceDatabase, TemporalExclusion
from fe_fusion_vpr_ros.errors import RECOVERABLE_ERRORS, ConfigError, FeFusionVprError
from fe_fusion_vpr_ros.events import CameraStream, EventFrame, PoseHistory
from fe_fusion_vpr_ros.network import OPTIMIZATIONS, DescriptorExtractor, build_model, model_fingerprint
from fe_fusion_vpr_ros.preprocess import InputPreprocessor
from msg_adapters import message_to_gray, stamp_to_ns

__all__ = ['MAP_MODES', 'Candidate', 'Keyframe', 'LoopClosurePipeline', 'LoopClosureResult',
           'NewestKeyframeWorker', 'PipelineConfig', 'PipelineError', 'PipelineStats']

#: ``localize``: search a fixed map; ``slam``: search, then add every keyframe.
MAP_MODES: tuple[str, ...] = ('localize', 'slam')
_NS = 1_000_000_000
_POSE_HISTORY = 512  # odometry messages kept for nearest-stamp lookup (seconds at 100 Hz)


class PipelineError(FeFusionVprError):
    """The pipeline cannot start (map, checkpoint) or cannot do what was asked."""


def _setting(description: str, *, dynamic: bool = False) -> dict[str, Any]:
    return {'description': description, 'dynamic': dynamic}


@dataclass(frozen=True)
class PipelineConfig:
    """Every setting of the pipeline; ``vpr_node`` declares one parameter per field.

    Field metadata: ``description`` (the parameter's) and ``dynamic`` (may change while
    running; all others are read-only).
    """

    checkpoint: str = field(default='', metadata=_setting(
        'network checkpoint (.pt); empty = the "model" config with seeded random weights (untrained)'))
    model: str = field(default='fe_fusion', metadata=_setting(
        'model variant name in models/ or YAML path, used only when checkpoint is empty'))
    seed: int = field(default=0, metadata=_setting('weight seed of the untrained network'))
    optimization: str = field(default='auto', metadata=_setting(
        f'inference path: auto or one of {", ".join(sorted(OPTIMIZATIONS))}'))
    torch_threads: int = field(default=0, metadata=_setting('torch intra-op threads; 0 = torch default'))
    map_mode: str = field(default='slam', metadata=_setting(
        'localize: search the fixed map at map_path; slam: also add every keyframe'))
    map_path: str = field(default='', metadata=_setting(
        'place database to load (required in localize mode; slam starts empty when empty)'))
    save_map_path: str = field(default='', metadata=_setting(
        'slam: save the map here (atomically) on shutdown and on ~/save_map; empty = never'))
    index_type: str = field(default='exact', metadata=_setting('index of a new (slam) map: exact or hnsw'))
    keyframe_interval_s: float = field(default=1.0, metadata=_setting(
        'at most one keyframe per this many seconds of image time', dynamic=True))
    min_travel_m: float = field(default=0.0, metadata=_setting(
        'with odometry: a keyframe needs this much travel since the last one; 0 = off', dynamic=True))
    max_pose_gap_s: float = field(default=0.2, metadata=_setting(
        'an odometry pose is used for an image within this many seconds of it'))
    k: int = field(default=5, metadata=_setting('candidates per query', dynamic=True))
    min_similarity: float = field(default=0.0, metadata=_setting(
        'candidates below this cosine similarity are dropped', dynamic=True))
    exclude_recent_s: float = field(default=30.0, metadata=_setting(
        'places stamped within this many seconds of the query are never candidates', dynamic=True))
    window_mode: str = field(default='interval', metadata=_setting(
        'event window: interval = since the previous image, fixed = fixed_window_s before it'))
    fixed_window_s: float = field(default=0.025, metadata=_setting('event window length in fixed mode'))
    max_latency_s: float = field(default=0.05, metadata=_setting(
        'wait at most this long (node clock) after an image for its events'))

    def __post_init__(self) -> None:
        for item in dataclasses.fields(self):
            value, kind = getattr(self, item.name), type(item.default)
            if kind is float and isinstance(value, int) and not isinstance(value, bool):
                object.__setattr__(self, item.name, value := float(value))
            if not isinstance(value, kind) or isinstance(value, bool):
                msg = f'{item.name}: expected {kind.__name__}, got {value!r}'
                raise ConfigError(msg)
            if isinstance(value, float) and not np.isfinite(value):
                msg = f'{item.name}: expected a finite number, got {value!r}'
                raise ConfigError(msg)
        choices = {'map_mode': MAP_MODES, 'optimization': ('auto', *sorted(OPTIMIZATIONS)),
                   'window_mode': ('fixed', 'interval')}
        for name, valid in choices.items():
            if getattr(self, name) not in valid:
                msg = f'{name}: {getattr(self, name)!r} is not one of {", ".join(valid)}'
                raise ConfigError(msg)
        positive = ('keyframe_interval_s', 'k', 'max_pose_gap_s', 'fixed_window_s')
        non_negative = ('min_travel_m', 'exclude_recent_s', 'max_latency_s', 'torch_threads')
        for name in positive + non_negative:
            value = getattr(self, name)
            if value < 0 or (name in positive and value == 0):
                msg = f'{name}: expected a {"positive" if name in positive else "non-negative"} number, got {value}'
                raise ConfigError(msg)
        if not -1.0 <= self.min_similarity <= 1.0:
            msg = f'min_similarity: expected a cosine similarity in [-1, 1], got {self.min_similarity}'
            raise ConfigError(msg)
        if self.map_mode == 'localize' and not self.map_path:
            raise ConfigError('map_mode localize needs map_path (the fixed map to search)')
        if self.map_mode == 'localize' and self.save_map_path:
            raise ConfigError('save_map_path is for slam mode: localize never changes its map')
        spec = IndexSpec(kind=self.index_type)  # raises DatabaseError listing the valid types
        if spec.min_training and self.map_mode == 'slam' and not self.map_path:
            msg = f'index_type {self.index_type!r} needs training descriptors: a map built live needs exact or hnsw'
            raise ConfigError(msg)

    @classmethod
    def dynamic_fields(cls) -> frozenset[str]:
        """Names of the settings that may change while the pipeline runs."""
        return frozenset(item.name for item in dataclasses.fields(cls) if item.metadata.get('dynamic'))


@dataclass(frozen=True)
class Keyframe:
    """An image selected for a query, with its event frame and (from odometry) pose."""

    stamp_ns: int
    gray: np.ndarray  # (H, W) float32 in [0, 1], sensor size
    event_frame: EventFrame
    position: tuple[float, float, float] | None = None
    orientation: tuple[float, float, float, float] | None = None  # x, y, z, w


@dataclass(frozen=True)
class Candidate:
    """One matched place, as the map knows it."""

    place_id: int
    similarity: float
    stamp_ns: int
    position: tuple[float, float, float] | None
    orientation: tuple[float, float, float, float] | None


@dataclass(frozen=True)
class LoopClosureResult:
    """What one keyframe query found; ``added_place_id`` is its id in a slam map."""

    stamp_ns: int
    candidates: tuple[Candidate, ...]
    added_place_id: int | None
    latency_s: float  # preprocess + network + search + add


@dataclass(frozen=True)
class PipelineStats:
    """Counters since start (a snapshot)."""

    images: int = 0
    event_messages: int = 0
    events: int = 0
    odometry: int = 0
    rejected_images: int = 0
    rejected_events: int = 0
    rejected_odometry: int = 0
    frames: int = 0
    incomplete_frames: int = 0
    keyframes: int = 0
    queries: int = 0
    failed_queries: int = 0
    map_size: int = 0
    last_latency_s: float = float('nan')


class LoopClosurePipeline:
    """Decode, pair, select, describe, search and (slam) add; see the module docstring."""

    def __init__(self, config: PipelineConfig, *, extractor: DescriptorExtractor | None = None) -> None:
        self._config = config
        if config.torch_threads:
            torch.set_num_threads(config.torch_threads)
        self.untrained = extractor is None and not config.checkpoint
        self.extractor = extractor or _build_extractor(config)
        if self.extractor.fingerprint is None:  # a caller's extractor: maps must still name their model
            self.extractor.fingerprint = model_fingerprint(self.extractor.config, self.extractor.model.state_dict(),
                                                           self.extractor.pca)
        self.database = _open_map(config, self.extractor)
        self._stream = CameraStream(window_mode=config.window_mode,
                                    fixed_window_ns=round(config.fixed_window_s * _NS),
                                    max_latency_ns=round(config.max_latency_s * _NS))
        self._preprocessor: InputPreprocessor | None = None
        self._poses = PoseHistory(_POSE_HISTORY)
        self._last_keyframe: tuple[int, np.ndarray | None] | None = None  # stamp, position
        self._counts = dict.fromkeys(PipelineStats.__dataclass_fields__, 0)
        self._counts['last_latency_s'] = float('nan')

    @property
    def config(self) -> PipelineConfig:
        return self._config

    @property
    def stats(self) -> PipelineStats:
        builder = self._stream.builder.stats if self._stream.builder is not None else None
        return PipelineStats(**{**self._counts, 'map_size': len(self.database),
                                'frames': builder.frames if builder else 0,
                                'incomplete_frames': builder.incomplete_frames if builder else 0})

    def reconfigure(self, **changes: Any) -> PipelineConfig:
        """Change dynamic settings (validated); a read-only one raises :class:`ConfigError`."""
        fixed = sorted(set(changes) - PipelineConfig.dynamic_fields())
        if fixed:
            msg = f'{", ".join(fixed)}: read-only while running; dynamic: {sorted(PipelineConfig.dynamic_fields())}'
            raise ConfigError(msg)
        self._config = dataclasses.replace(self._config, **changes)
        return self._config

    # ------------------------------------------------------------ ingestion (one thread)
    @contextlib.contextmanager
    def _counting(self, role: str) -> Iterator[None]:
        try:
            yield
        except RECOVERABLE_ERRORS:
            self._counts[f'rejected_{role}'] += 1
            raise
        self._counts['event_messages' if role == 'events' else role] += 1

    def add_events(self, msg: Any) -> None:
        """An event message (any type EventStreamDecoder takes); before the first image it is dropped."""
        with self._counting('events'):
            self._counts['events'] += self._stream.add_event_message(msg).size

    def add_image(self, msg: Any, now_ns: int) -> None:
        """An Image or CompressedImage message; ``now_ns`` is the caller's clock."""
        with self._counting('images'):
            gray = message_to_gray(msg)
            expected = self._stream.sensor_size
            if expected is not None and gray.shape != expected:
                msg_text = (f'image of {gray.shape[1]}x{gray.shape[0]} pixels; '
                            f'this stream is {expected[1]}x{expected[0]}')
                raise PipelineError(msg_text)
            self._stream.add_image(gray, stamp_to_ns(msg.header.stamp), now_ns=now_ns)

    def add_odometry(self, msg: Any) -> None:
        """A ``nav_msgs/Odometry`` (or anything with ``header`` and ``pose.pose``): keyframe positions."""
        with self._counting('odometry'):
            try:
                stamp = stamp_to_ns(msg.header.stamp)
                p, q = msg.pose.pose.position, msg.pose.pose.orientation
                position, orientation = (float(p.x), float(p.y), float(p.z)), (float(q.x), float(q.y), float(q.z),
                                                                               float(q.w))
            except AttributeError as err:
                msg_text = f'odometry message {type(msg).__name__} lacks header.stamp or pose.pose: {err}'
                raise PipelineError(msg_text) from err
            if not np.isfinite(position).all() or not np.isfinite(orientation).all():
                raise PipelineError('odometry pose has non-finite values')
            self._poses.add(stamp, position, orientation)

    def poll(self, now_ns: int) -> list[Keyframe]:
        """Keyframes whose event frames are ready at ``now_ns``, oldest first."""
        keyframes = []
        for frame, gray in self._stream.poll(now_ns):
            if (keyframe := self._select(frame, gray)) is not None:
                keyframes.append(keyframe)
        return keyframes

    def _select(self, frame: EventFrame, gray: np.ndarray) -> Keyframe | None:
        pose = self._pose_at(frame.stamp_ns)
        position = np.asarray(pose[0]) if pose else None
        if self._last_keyframe is not None:
            last_stamp, last_position = self._last_keyframe
            if last_stamp <= frame.stamp_ns < last_stamp + round(self._config.keyframe_interval_s * _NS):
                return None  # (a stamp before the last keyframe is a restart: accept it)
            if (self._config.min_travel_m > 0 and position is not None and last_position is not None
                    and np.linalg.norm(position - last_position) < self._config.min_travel_m):
                return None
        self._last_keyframe = (frame.stamp_ns, position)
        self._counts['keyframes'] += 1
        return Keyframe(frame.stamp_ns, gray, frame, pose[0] if pose else None, pose[1] if pose else None)

    def _pose_at(self, stamp_ns: int) -> tuple[tuple, tuple] | None:
        return self._poses.nearest(stamp_ns, self._config.max_pose_gap_s * _NS)

    # ------------------------------------------------------------ processing (worker thread)
    def process(self, keyframe: Keyframe) -> LoopClosureResult:
        """Describe a keyframe, search the map, add it in slam mode."""
        started = time.perf_counter()
        config = self._config
        try:
            height, width = keyframe.gray.shape
            geometry = self._preprocessor.geometry if self._preprocessor else None
            if geometry is None or (geometry.sensor_height, geometry.sensor_width) != (height, width):
                self._preprocessor = InputPreprocessor.for_model(self.extractor.config, sensor_height=height,
                                                                 sensor_width=width)
            descriptor = self.extractor(self._preprocessor.frame(keyframe.gray),
                                        self._preprocessor.events(keyframe.event_frame.counts)).numpy()
            exclusion = TemporalExclusion(window_ns=round(config.exclude_recent_s * _NS))
            found = self.database.search(descriptor, config.k, min_similarity=config.min_similarity,
                                         exclusion=exclusion, query_stamps_ns=[keyframe.stamp_ns])[0]
            places = self.database.places(found.ids) if len(found.ids) else []
            candidates = tuple(Candidate(int(i), float(s), int(t), p.position, p.orientation)
                               for i, s, t, p in zip(found.ids, found.similarities, found.stamps_ns, places,
                                                     strict=True))
            added = None
            if config.map_mode == 'slam':
                place = Place(stamp_ns=keyframe.stamp_ns, position=keyframe.position,
                              orientation=keyframe.orientation)
                added = int(self.database.add(descriptor, [place])[0])
        except RECOVERABLE_ERRORS:
            self._counts['failed_queries'] += 1
            raise
        latency = time.perf_counter() - started
        self._counts['queries'] += 1
        self._counts['last_latency_s'] = latency
        return LoopClosureResult(keyframe.stamp_ns, candidates, added, latency)

    def save_map(self, path: str | None = None) -> Path:
        """Save the map atomically to ``path`` or ``save_map_path``; returns the version folder."""
        target = path or self._config.save_map_path
        if not target:
            raise PipelineError('save_map: no path given and save_map_path is empty')
        if self._config.map_mode != 'slam':
            raise PipelineError('save_map: localize mode never changes its map; nothing to save')
        return self.database.save(target)


def _build_extractor(config: PipelineConfig) -> DescriptorExtractor:
    if config.checkpoint:
        return DescriptorExtractor.from_checkpoint(config.checkpoint, optimization=config.optimization)
    return DescriptorExtractor(build_model(config.model, seed=config.seed), optimization=config.optimization)


def _open_map(config: PipelineConfig, extractor: DescriptorExtractor) -> PlaceDatabase:
    if config.map_path:
        if not Path(config.map_path).exists():
            msg = f'map_path {config.map_path}: no such place database (leave map_path empty to start a new map)'
            raise PipelineError(msg)
        try:
            return PlaceDatabase.load(config.map_path, model_fingerprint=extractor.fingerprint,
                                      dimension=extractor.descriptor_dim)
        except FeFusionVprError as err:
            source = config.checkpoint or f'untrained {config.model!r} (seed {config.seed})'
            msg = (f'map_path {config.map_path} cannot be used with the network {source} '
                   f'(fingerprint {extractor.fingerprint}): {err}')
            raise PipelineError(msg) from err
    return PlaceDatabase.create(extractor.descriptor_dim, extractor.fingerprint, config.index_type)


class NewestKeyframeWorker:
    """A thread that processes the newest submitted keyframe; older waiting ones are dropped.

    ``on_result`` gets each :class:`LoopClosureResult`, ``on_error`` each recoverable
    error (the thread goes on); both run on the worker thread.
    """

    def __init__(self, process: Callable[[Keyframe], LoopClosureResult],
                 on_result: Callable[[LoopClosureResult], None], on_error: Callable[[Exception], None]) -> None:
        self._process, self._on_result, self._on_error = process, on_result, on_error
        self._slot: Keyframe | None = None
        self._condition = threading.Condition()
        self._stopping = False
        self.dropped = 0
        self.busy = False
        self._thread = threading.Thread(target=self._run, name='keyframe-worker', daemon=True)
        self._thread.start()

    def submit(self, keyframe: Keyframe) -> None:
        """Queue ``keyframe``, replacing (and counting) one that still waits."""
        with self._condition:
            if self._slot is not None:
                self.dropped += 1
            self._slot = keyframe
            self._condition.notify()

    def idle(self) -> bool:
        """Nothing waits and nothing runs."""
        with self._condition:
            return self._slot is None and not self.busy

    def stop(self, timeout_s: float = 10.0) -> None:
        """Finish the running keyframe (not the waiting one) and end the thread."""
        with self._condition:
            self._stopping = True
            self._condition.notify()
        self._thread.join(timeout_s)

    def _run(self) -> None:
        while True:
            with self._condition:
                while self._slot is None and not self._stopping:
                    self._condition.wait()
                if self._stopping:
                    return
                keyframe, self._slot, self.busy = self._slot, None, True
            try:
                self._on_result(self._process(keyframe))
            except RECOVERABLE_ERRORS as err:
                self._on_error(err)
            finally:
                with self._condition:
                    self.busy = False
