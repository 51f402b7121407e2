"""Live loop closure, ROS-free: plain data in, ranked candidate places out.

:class:`LoopClosurePipeline` is everything ``vpr_node`` does, behind calls a test makes
without DDS. The caller converts messages at its boundary (:mod:`msg_adapters`): images
arrive as grayscale arrays with their stamps, event messages as raw serialized bytes (an
rclpy ``raw=True`` subscription or a bag record alike), poses as stamped tuples.
Ingestion is :attr:`LoopClosurePipeline.ingestion`, the
:class:`~fe_fusion_vpr_ros.pipeline.ingestion.KeyframeIngestion` the bag tools use too:
each of its ``add_*`` calls and ``poll`` (with the caller's clock) return the keyframes
that became ready. :meth:`~LoopClosurePipeline.process` then preprocesses, describes, searches the map with a
temporal exclusion window (so the frames just before a query never fill the top k),
verifies the top k geometrically (``verify``: ORB features of the keyframe against those
the map stored for each place, RANSAC with the camera intrinsics, see
:mod:`fe_fusion_vpr_ros.verification`; ``verify_failed`` flags or drops the candidates
that fail), flags the verified candidates that the keyframes before confirm (``consistent``,
:mod:`.consistency`) and, in ``slam`` mode, adds the keyframe with its features. With
``sequence_length`` > 1 the candidates are ranked by sequence matching over the last
keyframes instead (:mod:`.sequences`): each candidate's ``similarity`` is then the mean
cosine along its best line, ``frame_similarity`` the keyframe's own, ``sequence_length``
how many keyframes the line spans (fewer until that many were seen).

Intrinsics: the ``camera_fx``... settings when ``camera_fx`` > 0, else those given to
:meth:`LoopClosurePipeline.set_intrinsics` (the node's CameraInfo subscription), scaled to
the keyframe size; without any, verification fits a fundamental matrix or homography and
gives inliers but no relative pose (:attr:`LoopClosurePipeline.intrinsics_source` says
which holds).

Threads: ingestion runs on one thread (the executor's), processing on another
(:class:`~fe_fusion_vpr_ros.pipeline.NewestKeyframeWorker`). Each counter has a single
writer; the place database has its own readers-writer lock for save-while-adding.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fe_fusion_vpr_ros.database import Place, TemporalExclusion
from fe_fusion_vpr_ros.errors import ConfigError
from fe_fusion_vpr_ros.network import DescriptorExtractor
from fe_fusion_vpr_ros.pipeline.components import build_extractor, open_map, with_fingerprint
from fe_fusion_vpr_ros.pipeline.config import PipelineConfig
from fe_fusion_vpr_ros.pipeline.consistency import ClosureEnd, ConsistencyTracker
from fe_fusion_vpr_ros.pipeline.describer import KeyframeDescriber
from fe_fusion_vpr_ros.pipeline.errors import PipelineError
from fe_fusion_vpr_ros.pipeline.ingestion import KeyframeIngestion
from fe_fusion_vpr_ros.pipeline.keyframes import Candidate, Keyframe, LoopClosureResult, PipelineStats
from fe_fusion_vpr_ros.pipeline.localization import PoseEstimate, estimate_pose
from fe_fusion_vpr_ros.pipeline.map_frames import parse_frames, served_frame
from fe_fusion_vpr_ros.pipeline.sequences import MapSequences
from fe_fusion_vpr_ros.positions import PositionTrack
from fe_fusion_vpr_ros.verification import (
    CameraIntrinsics,
    IntrinsicsError,
    PlaceFeatures,
    edge_variances,
    verify_candidates,
)
from msg_adapters import NS_PER_S
from msg_adapters.counters import Counters

__all__ = ['LoopClosurePipeline']


class LoopClosurePipeline:
    """Pair, select, describe, search and (slam) add; see the module docstring."""

    def __init__(self, config: PipelineConfig, *, extractor: DescriptorExtractor | None = None,
                 track: PositionTrack | None = None, live_poses: bool = False) -> None:
        self._config = config
        if config.torch_threads:
            torch.set_num_threads(config.torch_threads)
        #: The network is not a trained one: no checkpoint, or one whose metadata lacks ``trained: true``.
        self.untrained = extractor is None and not config.checkpoint
        self.extractor = with_fingerprint(extractor) if extractor is not None else build_extractor(config)
        if config.checkpoint and not self.extractor.trained:
            self.untrained = True
        self.database = open_map(config, self.extractor)
        #: Why sequence matching is off although ``sequence_length`` > 1 asks for it ('' otherwise): a
        #: map whose index keeps no descriptors is searched with single keyframes (a start-up note says so).
        self.sequences_off = MapSequences.unavailable(self.database) if config.sequence_length > 1 else ''
        #: Sequence matching against the map, when ``sequence_length`` > 1 and the map allows it.
        self.sequences = (MapSequences(self.database, config.sequence)
                          if config.sequence_length > 1 and not self.sequences_off else None)
        # Places this run adds form one traverse of their own: sequences never run into a saved session.
        started = time.gmtime()
        self._session = f'vpr session {time.strftime("%Y-%m-%dT%H:%M:%SZ", started)}'
        #: This run's session, as a map saved in a session frame (odom) records it: later runs rename that frame.
        self.session_tag = time.strftime('%Y%m%dT%H%M%SZ', started)
        self._persistent_frames = parse_frames(config.persistent_frames)
        #: The name this run gives the loaded map's positions (map_frames.served_frame): its recorded
        #: frame, or ``<frame>@<session>`` for another session's odometry frame; None: it records none.
        self.loaded_map_frame = served_frame(self.database.reference_frame, persistent=self._persistent_frames,
                                      map_mode=config.map_mode, map_path=config.map_path)
        # A fixed (localize) map without features can verify nothing: no keyframe pays for extraction.
        self._verifiable = config.map_mode == 'slam' or self.database.places_with_features > 0
        #: The ingestion (one thread): ``add_image``/``add_events``/``add_pose`` inside ``ingesting``.
        self.ingestion = KeyframeIngestion(config, track=track, live_poses=live_poses)
        self._describer = KeyframeDescriber(self.extractor)
        self._counts = Counters(PipelineStats)
        self._upgrade: threading.Thread | None = None  # the background index rebuild, once started
        self._camera_intrinsics: CameraIntrinsics | None = None  # from set_intrinsics (CameraInfo)
        self._intrinsics_cache: tuple[tuple[object, int, int], CameraIntrinsics | None] | None = None
        self._camera_info: tuple[int, int, CameraIntrinsics | None] | None = None  # the last one applied
        self._camera_info_problem = ''  # why the CameraInfo in effect has no usable calibration
        self._reported_problems: set[str] = set()  # those reasons, each returned (logged) once
        # The frame of this run's published positions, once decided (positions_frame); written by the
        # worker only. _odometry_seen: the ingestion has noted an odometry frame (named or not).
        self._run_frame: str | None = None
        self._odometry_seen = False
        #: A slam run's odometry names another frame than its positions' (the first such; '' none):
        #: the places it adds mix two frames under one name (``/diagnostics`` warns).
        self.frame_conflict = ''
        self._consistency = ConsistencyTracker(config.consistency_frames)  # the worker's alone

    @property
    def config(self) -> PipelineConfig:
        return self._config

    @property
    def stats(self) -> PipelineStats:
        return self._counts.snapshot(**dataclasses.asdict(self.ingestion.stats), map_size=len(self.database))

    def set_intrinsics(self, intrinsics: CameraIntrinsics | None) -> None:
        """Calibration for verification (e.g. from CameraInfo); the camera_fx... settings win when set."""
        if intrinsics is not None and not isinstance(intrinsics, CameraIntrinsics):
            msg = f'set_intrinsics: expected CameraIntrinsics or None, got {type(intrinsics).__name__}'
            raise PipelineError(msg)
        self._camera_intrinsics = intrinsics

    def apply_camera_info(self, message: Any) -> str:
        """A ``sensor_msgs/CameraInfo`` (rclpy or rosbags): the image size and the intrinsics.

        Returns what changed, as a log line, or ``''`` when nothing did (cameras repeat it
        with every image). A CameraInfo whose calibration cannot be used (``k`` all zero, a
        focal length that is not a positive finite number, a distortion model or coefficient
        count the code cannot undo) still fixes the image size; verification then falls back
        to the no-intrinsics path (fundamental matrix or homography: inliers, no relative pose)
        and :attr:`intrinsics_problem` says why until a usable one arrives. Each such reason
        is returned once per run (a bad camera repeats it with every image; the caller logs the
        line as a warning while :attr:`intrinsics_problem` is set); the latest CameraInfo is
        the one in effect, so a later good one is taken and a later bad one drops the calibration.
        """
        try:
            intrinsics, reason = CameraIntrinsics.from_camera_info(message), ''
        except IntrinsicsError as err:
            intrinsics, reason = None, str(err)
        if intrinsics is not None:
            width, height = intrinsics.width, intrinsics.height
        else:
            try:
                bx, by = (max(int(getattr(message, name, 0) or 0), 1) for name in ('binning_x', 'binning_y'))
                width, height = int(message.width) // bx, int(message.height) // by
            except (AttributeError, TypeError, ValueError) as err:
                msg = f'camera info: expected integer width, height and binning ({err})'
                raise PipelineError(msg) from err
        if self._camera_info == (width, height, intrinsics) and self._camera_info_problem == reason:
            return ''
        self.ingestion.set_camera_size(width, height)
        self.set_intrinsics(intrinsics)
        self._camera_info = (width, height, intrinsics)
        self._camera_info_problem = reason
        if intrinsics is None:
            if reason in self._reported_problems:  # reported once; /diagnostics keeps saying it
                return ''
            self._reported_problems.add(reason)
            return (f'{width}x{height} images, no usable calibration ({reason}); verification falls back to a '
                    'fundamental matrix or homography: inliers, no relative pose')
        return f'{width}x{height} images, fx {intrinsics.fx:.1f} fy {intrinsics.fy:.1f}'

    @property
    def intrinsics_problem(self) -> str:
        """Why the CameraInfo in effect gives verification no calibration (``''``: none is wrong).

        Empty too when the ``camera_fx``... settings are used (they win over any CameraInfo)
        or no CameraInfo arrived yet (the start-up note says verification waits for one).
        """
        return '' if self._config.camera_fx > 0 else self._camera_info_problem

    @property
    def intrinsics_source(self) -> str:
        """Where verification's calibration comes from: ``settings``, ``camera_info`` or ``none``."""
        if self._config.camera_fx > 0:
            return 'settings'
        return 'camera_info' if self._camera_intrinsics is not None else 'none'

    def intrinsics_for(self, width: int, height: int) -> CameraIntrinsics | None:
        """The calibration for ``width`` x ``height`` keyframes (scaled from another image size)."""
        config = self._config
        source = (config.camera_fx, config.camera_fy, config.camera_cx, config.camera_cy) \
            if config.camera_fx > 0 else self._camera_intrinsics
        key = (source, width, height)
        if self._intrinsics_cache is not None and self._intrinsics_cache[0] == key:
            return self._intrinsics_cache[1]
        if config.camera_fx > 0:
            fx, fy, cx, cy = source
            intrinsics = CameraIntrinsics(fx=fx, fy=fy or fx, cx=(width - 1) / 2 if cx < 0 else cx,
                                          cy=(height - 1) / 2 if cy < 0 else cy, width=width, height=height)
        elif self._camera_intrinsics is None:
            intrinsics = None
        else:
            intrinsics = self._camera_intrinsics
            if (intrinsics.width, intrinsics.height) != (width, height):
                intrinsics = intrinsics.scaled(width, height)
        self._intrinsics_cache = (key, intrinsics)
        return intrinsics

    def reconfigure(self, **changes: Any) -> PipelineConfig:
        """Change dynamic settings (validated); a read-only one raises :class:`ConfigError`."""
        fixed = sorted(set(changes) - PipelineConfig.dynamic_fields())
        if fixed:
            msg = f'{", ".join(fixed)}: read-only while running; dynamic: {sorted(PipelineConfig.dynamic_fields())}'
            raise ConfigError(msg)
        self._config = dataclasses.replace(self._config, **changes)
        self.ingestion.reconfigure(self._config)
        if self.sequences is not None:
            self.sequences.retune(self._config.sequence)
        return self._config

    def set_camera_to_base(self, translation: Sequence[float], rotation: Sequence[float]) -> PipelineConfig:
        """A new camera mounting (the optical frame in the base frame), e.g. from tf2; validated like the settings.

        The ``camera_to_base_*`` settings are read-only to parameter changes (a mounting does
        not move while the robot runs); the node calls this once it has looked the mounting
        up. Later queries use it; a rotation that is not a unit quaternion raises ConfigError.
        """
        names = [f'camera_to_base_{axis}' for axis in ('x', 'y', 'z', 'qx', 'qy', 'qz', 'qw')]
        values = [float(v) for v in (*translation, *rotation)]
        if len(values) != len(names):
            msg = f'camera_to_base: expected 3 translation and 4 rotation numbers, got {len(values)}'
            raise ConfigError(msg)
        self._config = dataclasses.replace(self._config, **dict(zip(names, values, strict=True)))
        return self._config

    def note_positions_frame(self, frame_id: str) -> None:
        """The frame of the live poses (odometry ``header.frame_id``): a slam map records the first one given.

        In slam mode place positions are those poses, so a map saved later names their frame; a
        map that already names one (loaded, or noted before) keeps it, and odometry in another
        frame is a conflict (:attr:`frame_conflict`, the first one). In localize mode the
        positions are the map's, whatever the live odometry calls its own frame: nothing is noted.
        """
        self._odometry_seen = True
        if self._config.map_mode != 'slam' or not frame_id:
            return
        named = self.database.reference_frame.get('frame_id') or self._run_frame
        # Recorded only while it can still be this run's frame: once results went out under
        # another name, the saved map must not claim their positions were in this one.
        if not self.database.reference_frame.get('frame_id') and self._run_frame in (None, frame_id):
            self.database.reference_frame['frame_id'] = frame_id
            if frame_id not in self._persistent_frames:  # another session's odom is not this one's
                self.database.reference_frame['session'] = self.session_tag
        elif frame_id != named and not self.frame_conflict:
            # The places added from here on carry these positions under the other name: said, not hidden.
            self.frame_conflict = f'odometry in {frame_id!r} but the positions are named {named!r}'

    def positions_frame(self, default: str, *, odometry_expected: bool = False) -> str | None:
        """The ``frame_id`` of this run's published positions: decided once, then never changed.

        Decided at the first call that can: the map's recorded frame (a loaded map's, renamed when it
        is another session's odometry frame, :attr:`loaded_map_frame`; or in slam mode the first odometry
        frame noted); else ``default`` (the node's ``map_frame``). A slam
        run whose positions come from odometry (``odometry_expected``) waits for the first
        odometry message to name the frame: until then the answer is None (the node publishes
        nothing: at the start of a run every place is within ``exclude_recent_s`` anyway), so
        one run never labels its results with two frames.
        """
        if self._run_frame is None:
            recorded = self.loaded_map_frame or self.database.reference_frame.get('frame_id')
            waiting = self._config.map_mode == 'slam' and odometry_expected and not self._odometry_seen
            if recorded or not waiting:
                self._run_frame = recorded or default
        return self._run_frame

    def pose_estimate(self, result: LoopClosureResult) -> PoseEstimate | None:
        """Localize mode's pose of the query from ``result``'s best verified candidate (:func:`estimate_pose`).

        ``min_inliers``, ``pose_sigma_m`` and ``pose_sigma_rad`` are the current settings;
        None when no candidate was verified with a position.
        """
        config = self._config
        return estimate_pose(result.candidates, min_inliers=config.min_inliers, sigma_m=config.pose_sigma_m,
                             sigma_rad=config.pose_sigma_rad)

    # ------------------------------------------------------------ processing (worker thread)
    def process(self, keyframe: Keyframe) -> LoopClosureResult:
        """Describe a keyframe, search the map, add it in slam mode."""
        started = time.perf_counter()
        config = self._config
        try:
            height, width = keyframe.gray.shape
            descriptor = self._describer.descriptor(keyframe)
            exclusion = TemporalExclusion(window_ns=round(config.exclude_recent_s * NS_PER_S))
            candidates = (self._sequence_candidates(descriptor, keyframe.stamp_ns, exclusion)
                          if self.sequences is not None else self._frame_candidates(descriptor, keyframe.stamp_ns,
                                                                                    exclusion))
            features = self._features(keyframe) if config.verify and self._verifiable else None
            if features is not None and candidates:
                candidates = self._verified(candidates, features, width, height)
            candidates = self._consistent(keyframe, candidates)
            added = None
            if config.map_mode == 'slam':
                place = Place(stamp_ns=keyframe.stamp_ns, sequence=self._session, position=keyframe.position,
                              orientation=keyframe.orientation)
                added = int(self.database.add(descriptor, [place], features=[features])[0])
                if self.sequences is not None:
                    self.sequences.added(descriptor, place)
                self._maybe_upgrade_index()
        except Exception:  # counted whatever it is; the worker reports it and goes on
            self._counts.add('failed_queries')
            raise
        latency = time.perf_counter() - started
        self._counts.add('queries')
        self._counts.set('last_latency_s', latency)
        return LoopClosureResult(keyframe.stamp_ns, candidates, added, latency, position=keyframe.position,
                                 verification_ran=features is not None)

    def _frame_candidates(self, descriptor: np.ndarray, stamp_ns: int,
                          exclusion: TemporalExclusion) -> tuple[Candidate, ...]:
        config = self._config
        found = self.database.search(descriptor, config.k, min_similarity=config.min_similarity,
                                     exclusion=exclusion, query_stamps_ns=[stamp_ns])[0]
        places = self.database.places(found.ids) if len(found.ids) else []
        return tuple(Candidate(int(i), float(s), int(t), p.position, p.orientation)
                     for i, s, t, p in zip(found.ids, found.similarities, found.stamps_ns, places, strict=True))

    def _sequence_candidates(self, descriptor: np.ndarray, stamp_ns: int,
                             exclusion: TemporalExclusion) -> tuple[Candidate, ...]:
        config = self._config
        band = self.database.search(descriptor, config.sequence_band_k, exclusion=exclusion,
                                    query_stamps_ns=[stamp_ns])[0]
        ranked = self.sequences.rank(descriptor, band.ids, stamp_ns, exclusion, config.k)
        similarities = 1.0 - ranked.differences
        keep = similarities >= config.min_similarity
        ids = ranked.ids[keep]
        places = self.database.places(ids) if len(ids) else []
        return tuple(Candidate(int(i), float(s), p.stamp_ns, p.position, p.orientation, frame_similarity=float(f),
                               sequence_length=ranked.length)
                     for i, s, f, p in zip(ids, similarities[keep], 1.0 - ranked.frame_differences[keep], places,
                                           strict=True))

    def _features(self, keyframe: Keyframe) -> PlaceFeatures | None:
        features = self._describer.features(keyframe)
        if features is None:  # the describer's small-frame policy: searched, not verified
            self._counts.add('failed_feature_extractions')
        return features

    def _verified(self, candidates: tuple[Candidate, ...], features: PlaceFeatures, width: int,
                  height: int) -> tuple[Candidate, ...]:
        """The candidates with their verification; failed ones dropped when ``verify_failed`` is drop."""
        config = self._config
        checks = verify_candidates(features, self.database.features([c.place_id for c in candidates]),
                                   intrinsics=self.intrinsics_for(width, height), min_inliers=config.min_inliers)
        mounting = config.camera_to_base
        rows = []
        for c, v in zip(candidates, checks, strict=True):
            base_rotation, base_translation = mounting.to_base(v.rotation, v.translation)
            rows.append(dataclasses.replace(c, verified=v.verified, inliers=v.inliers, rotation=v.rotation,
                                            translation=v.translation,
                                            verify_method=v.method if v.verified else 'failed',
                                            modality=v.modality, matches=v.matches, base_rotation=base_rotation,
                                            base_translation=base_translation,
                                            variances=edge_variances(v.method, v.modality, v.inliers)
                                            if v.verified else None))
        verified = tuple(rows)
        passed = sum(c.verified for c in verified)
        self._counts.add('verified_candidates', passed)
        self._counts.add('unverified_candidates', len(verified) - passed)
        return tuple(c for c in verified if c.verified) if config.verify_failed == 'drop' else verified

    def _consistent(self, keyframe: Keyframe, candidates: tuple[Candidate, ...]) -> tuple[Candidate, ...]:
        """The candidates with their ``consistent`` flag (a keyframe without verified ones breaks every chain)."""
        verified = [c.place_id for c in candidates if c.verified]
        # One traverse = one (bag, sequence), as for sequence matching (pipeline.sequences).
        traverses = {place_id: (place.source_bag, place.sequence) for place_id, place in
                     zip(verified, self.database.places(verified) if verified else [], strict=True)}
        ends = [ClosureEnd(traverses[c.place_id], c.stamp_ns, c.position) if c.verified else None
                for c in candidates]
        flags = self._consistency.update(keyframe.stamp_ns, keyframe.position, ends)
        return tuple(dataclasses.replace(c, consistent=flag) if flag else c
                     for c, flag in zip(candidates, flags, strict=True))

    def _maybe_upgrade_index(self) -> None:
        """A growing exact map becomes approximate in the background, before exact search gets slow."""
        config = self._config
        if (not config.index_upgrade_places or len(self.database) < config.index_upgrade_places
                or self.database.index_spec.kind != 'exact' or self._upgrade is not None):
            return

        def rebuild() -> None:
            try:
                self.database.rebuild_index(config.index_upgrade_type)
                self._counts.add('index_upgrades')
            except Exception:  # the map stays exact and usable; counted for diagnostics
                self._counts.add('failed_index_upgrades')

        self._upgrade = threading.Thread(target=rebuild, name='index-upgrade', daemon=True)
        self._upgrade.start()

    @property
    def index_upgrade_running(self) -> bool:
        """The background index rebuild has started and not ended."""
        return self._upgrade is not None and self._upgrade.is_alive()

    def wait_for_index_upgrade(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for a running background rebuild; True when none runs any more.

        A process that stops should wait for it: a save then holds the new index, and no
        thread is left inside FAISS when the interpreter shuts down.
        """
        if self._upgrade is not None:
            self._upgrade.join(timeout_s)
        return not self.index_upgrade_running

    def save_map(self, path: str | None = None) -> Path:
        """Save the map atomically to ``path`` or ``save_map_path``; returns the version folder."""
        target = path or self._config.save_map_path
        if not target:
            raise PipelineError('save_map: no path given and save_map_path is empty')
        if self._config.map_mode != 'slam':
            raise PipelineError('save_map: localize mode never changes its map; nothing to save')
        return self.database.save(target)
