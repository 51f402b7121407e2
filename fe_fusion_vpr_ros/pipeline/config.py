"""Every setting of the live pipeline, validated once: :class:`PipelineConfig`."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fe_fusion_vpr_ros.database import IndexSpec
from fe_fusion_vpr_ros.errors import ConfigError
from fe_fusion_vpr_ros.matching import SequenceSettings
from fe_fusion_vpr_ros.network import DEFAULT_MODEL, OPTIMIZATIONS
from fe_fusion_vpr_ros.pipeline.map_frames import DEFAULT_PERSISTENT_FRAMES
from fe_fusion_vpr_ros.settings import check_ranges, setting
from fe_fusion_vpr_ros.verification import (
    MIN_INLIERS,
    OPTICAL_TO_BASE,
    UNIT_TOLERANCE,
    CameraMounting,
    VerificationError,
)
from msg_adapters import MAX_IMAGE_PIXELS
from msg_adapters.registry import lookup

__all__ = ['MAP_MODES', 'VERIFY_FAILED', 'PipelineConfig']

#: ``localize``: search a fixed map; ``slam``: search, then add every keyframe.
MAP_MODES: tuple[str, ...] = ('localize', 'slam')
#: What becomes of a candidate that fails geometric verification: kept with ``verified`` 0, or removed.
VERIFY_FAILED: tuple[str, ...] = ('flag', 'drop')
_WINDOW_MODES = ('fixed', 'interval')
_UNIT = (-1.0 - UNIT_TOLERANCE, 1.0 + UNIT_TOLERANCE)  # a quaternion component, rounded


@dataclass(frozen=True)
class PipelineConfig:
    """Every setting of the pipeline; ``vpr_node`` declares one parameter per field.

    Field metadata (:func:`fe_fusion_vpr_ros.settings.setting`): ``description`` (the
    parameter's) and ``dynamic`` (may change while running; all others are read-only).
    """

    checkpoint: str = setting(
        '', 'network checkpoint: a .pt path, or the name of one shipped in models/ (fe_fusion_general); '
            'empty = the "model" config with seeded random weights (untrained)')
    model: str = setting(DEFAULT_MODEL,
                         'model variant name in models/ or YAML path, used only when checkpoint is empty')
    seed: int = setting(0, 'weight seed of the untrained network', bounds=(0, 2**31 - 1))
    optimization: str = setting('auto', f'inference path: auto or one of {", ".join(sorted(OPTIMIZATIONS))}')
    torch_threads: int = setting(0, 'torch intra-op threads; 0 = torch default', bounds=(0, 256))
    map_mode: str = setting('slam', 'localize: search the fixed map at map_path; slam: also add every keyframe')
    map_path: str = setting('', 'place database to load (required in localize mode; slam starts empty when empty)')
    save_map_path: str = setting(
        '', 'slam: save the map here (atomically) on shutdown and on ~/save_map; empty = never')
    persistent_frames: str = setting(
        DEFAULT_PERSISTENT_FRAMES, 'comma-separated frames whose origin is the same in every session; a map saved '
        'in another (odom) is served as <frame>@<session> in localize mode and cannot be continued in slam mode')
    index_type: str = setting('exact', 'index of a new (slam) map: exact or hnsw')
    index_upgrade_places: int = setting(
        10000, 'slam: once the map has this many places, rebuild it as index_upgrade_type in the background '
        '(queries go on meanwhile); 0 = never', bounds=(0, 10**9))
    index_upgrade_type: str = setting('hnsw', 'the index a growing slam map is rebuilt as')
    keyframe_interval_s: float = setting(1.0, 'at most one keyframe per this many seconds of image time',
        dynamic=True, bounds=(1e-9, 3600.0))
    min_travel_m: float = setting(
        0.0, 'with odometry: a keyframe needs this much travel since the last one; 0 = off',
        dynamic=True, bounds=(0.0, 1000.0))
    max_pose_gap_s: float = setting(
        1.0, 'an image gets a position when the nearest pose or GPS fix is within this many seconds (interpolated)',
        bounds=(1e-9, 60.0))
    k: int = setting(5, 'candidates per query', dynamic=True, bounds=(1, 1000))
    min_similarity: float = setting(0.0, 'candidates below this cosine similarity are dropped',
        dynamic=True, bounds=(-1.0, 1.0))
    sequence_length: int = setting(
        10, 'rank candidates by sequence matching over the last this many keyframes (SeqSLAM lines through the '
        "map's place order, within one traverse); 1 = single keyframes", bounds=(1, 100))
    sequence_max_gap_s: float = setting(
        10.0, 'sequence matching: keyframes (and map places) further apart in time than this, or stepping back, '
        'start a new sequence', bounds=(1e-3, 1e6))
    sequence_band_k: int = setting(
        10, 'sequence matching: line ends come from this many single-frame matches of each recent keyframe',
        bounds=(1, 1000))
    exclude_recent_s: float = setting(
        30.0, 'places stamped within this many seconds of the query are never candidates',
        dynamic=True, bounds=(0.0, 1e6))
    verify: bool = setting(
        True, 'geometric verification of the top k (ORB + RANSAC); slam maps then store each place\'s features',
        dynamic=True)
    min_inliers: int = setting(MIN_INLIERS, 'RANSAC inliers a candidate needs to be verified', dynamic=True,
                               bounds=(5, 100000))
    verify_failed: str = setting('flag', 'candidates failing verification: flag (kept, verified = 0) or drop',
                                 dynamic=True)
    consistency_frames: int = setting(
        3, 'a verified candidate is consistent (the consistent field) when this many consecutive query keyframes, '
        'it included, matched adjacent places of one traverse with coherent motion; 1 = every verified one '
        '(3: the one setting with no wrong closure in bench/results/bench_consistency.md)',
        bounds=(1, 20))
    camera_fx: float = setting(0.0, 'focal length x (pixels) for verification; 0 = from CameraInfo, and without '
                               'one verification counts inliers only (no relative pose)', bounds=(0.0, 1e6))
    camera_fy: float = setting(0.0, 'focal length y (pixels); 0 = camera_fx', bounds=(0.0, 1e6))
    camera_cx: float = setting(-1.0, 'principal point x (pixels); -1 = image centre', bounds=(-1.0, 1e6))
    camera_cy: float = setting(-1.0, 'principal point y (pixels); -1 = image centre', bounds=(-1.0, 1e6))
    camera_to_base_x: float = setting(
        0.0, 'camera_to_base: the camera optical frame\'s origin in the robot base frame, x (m); rows\' base-frame '
        'poses (bqx.., btx..) and ~/pose use it', bounds=(-1e3, 1e3))
    camera_to_base_y: float = setting(0.0, 'camera_to_base translation y (m)', bounds=(-1e3, 1e3))
    camera_to_base_z: float = setting(0.0, 'camera_to_base translation z (m)', bounds=(-1e3, 1e3))
    camera_to_base_qx: float = setting(
        OPTICAL_TO_BASE[0], 'camera_to_base rotation: the optical frame (x right, y down, z forward) in the base '
        'frame (x forward, y left, z up), unit quaternion x; default (-0.5, 0.5, -0.5, 0.5): a forward-looking '
        'camera (REP 103)', bounds=_UNIT)
    camera_to_base_qy: float = setting(OPTICAL_TO_BASE[1], 'camera_to_base rotation quaternion y', bounds=_UNIT)
    camera_to_base_qz: float = setting(OPTICAL_TO_BASE[2], 'camera_to_base rotation quaternion z', bounds=_UNIT)
    camera_to_base_qw: float = setting(OPTICAL_TO_BASE[3], 'camera_to_base rotation quaternion w', bounds=_UNIT)
    pose_sigma_m: float = setting(
        5.0, 'localize ~/pose: position standard deviation at min_inliers inliers (shrinks as 1/sqrt(inliers))',
        dynamic=True, bounds=(1e-3, 1e4))
    pose_sigma_rad: float = setting(
        0.1, 'localize ~/pose: orientation standard deviation at min_inliers inliers, for a verified edge '
        'without its own variances', dynamic=True,
        bounds=(1e-4, 10.0))
    window_mode: str = setting(
        'interval', 'event window: interval = since the previous image, fixed = fixed_window_s before it')
    fixed_window_s: float = setting(0.025, 'event window length in fixed mode', bounds=(1e-6, 1.0))
    max_latency_s: float = setting(0.05, 'wait at most this long (node clock) after an image for its events',
        bounds=(0.0, 10.0))
    max_image_pixels: int = setting(
        MAX_IMAGE_PIXELS, 'compressed images claiming more pixels in their header are rejected before decoding',
        bounds=(1, 2**31 - 1))
    event_frame_period_s: float = setting(
        0.0, 'event cameras without frames: make an event frame every this many seconds of event time '
        '(no image topic is read); 0 = one event frame per image', bounds=(0.0, 10.0))
    sensor_width: int = setting(0, 'event sensor width when the event messages do not carry it (point clouds); '
                                '0 = from the messages', bounds=(0, 100000))
    sensor_height: int = setting(0, 'event sensor height, likewise', bounds=(0, 100000))
    restart_threshold_s: float = setting(
        1.0, 'event or image time stepping back by more than this is a restart (bag replayed, camera reset)',
        bounds=(1e-3, 3600.0))

    def __post_init__(self) -> None:
        for item in dataclasses.fields(self):
            value, kind = getattr(self, item.name), type(item.default)
            if kind is float and isinstance(value, int) and not isinstance(value, bool):
                object.__setattr__(self, item.name, value := float(value))
            if not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool):
                msg = f'{item.name}: expected {kind.__name__}, got {value!r}'
                raise ConfigError(msg)
            if isinstance(value, float) and not np.isfinite(value):
                msg = f'{item.name}: expected a finite number, got {value!r}'
                raise ConfigError(msg)
        choices = {'map_mode': MAP_MODES, 'optimization': ('auto', *sorted(OPTIMIZATIONS)),
                   'window_mode': _WINDOW_MODES, 'verify_failed': VERIFY_FAILED}
        for name, valid in choices.items():
            lookup(valid, getattr(self, name), what=name, error=ConfigError)
        check_ranges(self, ConfigError)  # upper bounds too: no setting can overflow a clock or an index
        if self.map_mode == 'localize' and not self.map_path:
            raise ConfigError('map_mode localize needs map_path (the fixed map to search)')
        if self.map_mode == 'localize' and self.save_map_path:
            raise ConfigError('save_map_path is for slam mode: localize never changes its map')
        spec = IndexSpec(kind=self.index_type)  # raises DatabaseError listing the valid types
        if spec.min_training and self.map_mode == 'slam' and not self.map_path:
            msg = f'index_type {self.index_type!r} needs training descriptors: a map built live needs exact or hnsw'
            raise ConfigError(msg)
        try:
            self.camera_to_base  # noqa: B018 - built to be checked: a mounting that is no rigid transform
        except VerificationError as err:
            msg = f'camera_to_base_qx, camera_to_base_qy, camera_to_base_qz, camera_to_base_qw: {err}'
            raise ConfigError(msg) from err
        upgrade = IndexSpec(kind=self.index_upgrade_type)  # a typo fails at start, not at the 10,000th place
        if self.sequence_length > 1 and self.index_upgrade_places and not upgrade.keeps_vectors:
            msg = (f'index_upgrade_type {self.index_upgrade_type!r} keeps no full descriptors, which sequence '
                   f'matching (sequence_length {self.sequence_length}) reads after the upgrade: use hnsw, '
                   'index_upgrade_places 0 or sequence_length 1')
            raise ConfigError(msg)

    @property
    def continues_saved_map(self) -> bool:
        """``map_path`` and ``save_map_path`` name one directory: the pipeline saves the map it loaded."""
        return bool(self.map_path and self.save_map_path) and (
            Path(self.map_path).resolve() == Path(self.save_map_path).resolve())

    @property
    def camera_to_base(self) -> CameraMounting:
        """The ``camera_to_base_*`` settings as one mounting (the optical frame in the robot's base frame)."""
        return CameraMounting((self.camera_to_base_x, self.camera_to_base_y, self.camera_to_base_z),
                              (self.camera_to_base_qx, self.camera_to_base_qy, self.camera_to_base_qz,
                               self.camera_to_base_qw))

    @classmethod
    def dynamic_fields(cls) -> frozenset[str]:
        """Names of the settings that may change while the pipeline runs."""
        return frozenset(item.name for item in dataclasses.fields(cls) if item.metadata.get('dynamic'))

    @property
    def sequence(self) -> SequenceSettings:
        """Sequence matching's settings; the slopes follow the keyframe rule.

        With ``min_travel_m`` (keyframes by distance) a query and a map built the same way
        advance one place per keyframe whatever the speeds, and a stop adds no keyframes:
        0.8-1.25 places per keyframe. With keyframes by time the slope is the ratio of the
        two drives' speeds: 0.5-2 (a stop, slope 0, breaks the sequence).
        """
        slopes = (0.8, 1.25) if self.min_travel_m > 0 else (0.5, 2.0)
        return SequenceSettings(length=self.sequence_length, min_slope=slopes[0], max_slope=slopes[1],
                                max_gap_s=self.sequence_max_gap_s)

    @classmethod
    def distance_keyframes(cls, spacing_m: float, **overrides: Any) -> PipelineConfig:
        """Settings whose keyframes are one per ``spacing_m`` metres of travel, whatever the time between.

        The ingestion keeps an image as a keyframe when both ``keyframe_interval_s`` has
        passed and ``min_travel_m`` was travelled since the last one. Maps and training
        samples spaced by distance (``--spacing-m``) want travel alone to decide, so the
        interval is set to its smallest allowed value (1 ns: every image passes it), and
        an image without a position is kept. ``spacing_m`` 0 keeps every image;
        ``overrides`` set any other field.
        """
        return cls(**{'keyframe_interval_s': 1e-9, 'min_travel_m': spacing_m, **overrides})
