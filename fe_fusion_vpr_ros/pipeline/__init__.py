"""The live loop-closure pipeline, ROS-free (``vpr_node`` is a thin rclpy layer over it).

- :mod:`.config`: :class:`PipelineConfig`, every setting, validated.
- :mod:`.keyframes`: the data that flows (:class:`Keyframe`, :class:`Candidate`,
  :class:`LoopClosureResult`, :class:`PipelineStats`).
- :mod:`.ingestion`: :class:`KeyframeIngestion`, messages to keyframes, live and offline alike.
- :mod:`.describer`: :class:`KeyframeDescriber`, keyframes to network inputs, descriptors and
  verification features, live and offline alike (one preprocessor cache, one small-frame policy).
- :mod:`.loop_closure`: :class:`LoopClosurePipeline`, plain data in, (verified) candidates out.
- :mod:`.consistency`: :class:`ConsistencyTracker`, which verified candidates the keyframes before confirm.
- :mod:`.localization`: :func:`estimate_pose`, localize mode's pose from the verified match with the most inliers.
- :mod:`.map_frames`: which frame a loaded map's positions are in for this session (another
  session's ``odom`` is renamed in localize mode, refused in slam mode).
- :mod:`.health`: :class:`HealthMonitor` and :func:`assess_health`, one level, summary and
  every counter (the node's ``/diagnostics``).
- :mod:`.notes`: :func:`startup_notes`, :func:`verification_notes` and :func:`mounting_note`, what to
  know before it runs.
- :mod:`.components`: the network and the map a config names.
- :mod:`.worker`: :class:`NewestKeyframeWorker`, the processing thread.
"""

from __future__ import annotations

from fe_fusion_vpr_ros.pipeline.components import build_extractor, open_map
from fe_fusion_vpr_ros.pipeline.config import MAP_MODES, VERIFY_FAILED, PipelineConfig
from fe_fusion_vpr_ros.pipeline.consistency import ClosureEnd, ConsistencyTracker
from fe_fusion_vpr_ros.pipeline.describer import KeyframeDescriber, NetworkInputs, network_inputs
from fe_fusion_vpr_ros.pipeline.errors import PipelineError
from fe_fusion_vpr_ros.pipeline.health import (
    CallerCounters,
    Health,
    HealthLevel,
    HealthMonitor,
    LostMessages,
    assess_health,
)
from fe_fusion_vpr_ros.pipeline.ingestion import KeyframeIngestion
from fe_fusion_vpr_ros.pipeline.keyframes import Candidate, IngestionStats, Keyframe, LoopClosureResult, PipelineStats
from fe_fusion_vpr_ros.pipeline.localization import PoseEstimate, estimate_pose
from fe_fusion_vpr_ros.pipeline.loop_closure import LoopClosurePipeline
from fe_fusion_vpr_ros.pipeline.notes import Note, mounting_note, startup_notes, verification_notes
from fe_fusion_vpr_ros.pipeline.worker import NewestKeyframeWorker

__all__ = [
    'MAP_MODES',
    'VERIFY_FAILED',
    'CallerCounters',
    'Candidate',
    'ClosureEnd',
    'ConsistencyTracker',
    'Health',
    'HealthLevel',
    'HealthMonitor',
    'IngestionStats',
    'Keyframe',
    'KeyframeDescriber',
    'KeyframeIngestion',
    'LoopClosurePipeline',
    'LoopClosureResult',
    'LostMessages',
    'NetworkInputs',
    'NewestKeyframeWorker',
    'Note',
    'PipelineConfig',
    'PipelineError',
    'PipelineStats',
    'PoseEstimate',
    'assess_health',
    'build_extractor',
    'estimate_pose',
    'mounting_note',
    'network_inputs',
    'open_map',
    'startup_notes',
    'verification_notes',
]
