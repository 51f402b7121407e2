"""What a user should know about a pipeline before it runs, as ``(level, text)`` notes.

The levels are :mod:`logging`'s (``INFO``, ``WARNING``), so any caller logs them as they
come: ``vpr_node`` with its ROS logger, an offline tool with :func:`logging.log`. The
texts name the settings to change.
"""

from __future__ import annotations

import logging

from fe_fusion_vpr_ros.atomic import current_version
from fe_fusion_vpr_ros.errors import AtomicWriteError
from fe_fusion_vpr_ros.network.checkpoint import shipped_checkpoints
from fe_fusion_vpr_ros.pipeline.config import PipelineConfig
from fe_fusion_vpr_ros.pipeline.loop_closure import LoopClosurePipeline

__all__ = ['Note', 'mounting_note', 'startup_notes', 'verification_notes']

#: A note: its :mod:`logging` level and its text.
Note = tuple[int, str]


def startup_notes(pipeline: LoopClosurePipeline, *, odometry: bool) -> list[Note]:
    """The network (untrained, without PCA), keyframe selection (``min_travel_m`` without ``odometry``), sequences.

    And a map whose positions are another session's odometry frame, served renamed
    (:mod:`.map_frames`): a consumer looking for its ``odom`` must hear why it is not.

    And a ``save_map_path`` that holds a map this pipeline did not load: every save there
    would be refused (:meth:`~fe_fusion_vpr_ros.database.PlaceDatabase.save`), so the user
    hears it at start, not at shutdown.
    """
    config, extractor = pipeline.config, pipeline.extractor
    notes: list[Note] = []
    if config.save_map_path and not config.continues_saved_map:
        try:
            taken = current_version(config.save_map_path) is not None
        except AtomicWriteError:  # a damaged pointer: the save reports it
            taken = False
        if taken:
            notes.append((logging.WARNING, f'save_map_path {config.save_map_path} holds a map this node did not '
                                           'load: saves there will be refused; set map_path to it to continue '
                                           'that map, or choose another save_map_path'))
    recorded, served = pipeline.database.reference_frame.get('frame_id'), pipeline.loaded_map_frame
    if served and served != recorded:
        notes.append((logging.WARNING, f'the map {config.map_path} holds positions in {recorded!r} of an earlier '
                                       f'session, not this session\'s {recorded!r}: they are published as '
                                       f'{served!r} (persistent_frames: {config.persistent_frames})'))
    if pipeline.untrained:
        reason = extractor.metadata.get('untrained_reason')  # written by train for a best epoch 0
        source = (f'checkpoint {config.checkpoint} is not marked trained (metadata trained: '
                  f'{extractor.metadata.get("trained")!r}' + (f': {reason}' if reason else '') + ')'
                  if config.checkpoint
                  else f'{config.model!r} with random weights (seed {config.seed})')
        shipped = ''.join(f', or the shipped {name} (see models/{name}.md)' for name in shipped_checkpoints())
        notes.append((logging.WARNING, f'UNTRAINED network: {source}; pass a trained checkpoint for real loop '
                                       f'closures (fe-fusion-vpr train on your own recordings{shipped})'))
    if extractor.pca is None:
        notes.append((logging.INFO, f'descriptors are {extractor.descriptor_dim}-d: the network has no '
                                    'PCA-whitening (fe-fusion-vpr train fits one), so the map costs '
                                    f'{extractor.descriptor_dim * 4 // 1024} KiB per place'))
    if config.min_travel_m > 0 and not odometry:
        notes.append((logging.WARNING, 'min_travel_m has no effect without odom_topic: keyframes follow time only'))
    if pipeline.sequences_off:
        notes.append((logging.WARNING, f'sequence_length {config.sequence_length}: candidates from single keyframes '
                                       f'instead, because {pipeline.sequences_off}'))
    elif pipeline.sequences is not None and not (config.min_travel_m > 0 and odometry):
        notes.append((logging.INFO, f'sequence matching over {config.sequence_length} keyframes chosen by time: '
                                    'lines of 0.5-2 places per keyframe, and a stop breaks them; odometry with '
                                    'min_travel_m gives keyframes by distance'))
    return notes


def verification_notes(pipeline: LoopClosurePipeline, *, camera_info_topic: str) -> list[Note]:
    """Whether geometric verification can run, and where its intrinsics come from.

    ``camera_info_topic`` is where the caller reads ``sensor_msgs/CameraInfo`` (empty: nowhere).
    """
    config = pipeline.config
    if not config.verify:
        return [(logging.INFO, 'geometric verification is off (verify false): candidates are never verified')]
    notes: list[Note] = []
    if config.map_mode == 'localize' and pipeline.database.places_with_features == 0:
        notes.append((logging.WARNING, f'the map {config.map_path} stores no verification features (built with '
                                       '--no-features?): its candidates can never be verified; rebuild it with '
                                       'fe-fusion-vpr build-map'))
    if config.camera_fx > 0:
        notes.append((logging.INFO, 'verification intrinsics from the camera_fx.. parameters '
                                    f'(fx {config.camera_fx:g})'))
    else:
        topic = camera_info_topic or '(no camera_info_topic)'
        notes.append((logging.INFO, f'verification waits for CameraInfo on {topic} for intrinsics; until then it '
                                    'counts inliers of a fundamental matrix or homography, with no relative pose'))
    return notes


def mounting_note(config: PipelineConfig) -> Note:
    """The ``camera_to_base`` mounting the base-frame poses (rows' ``bq*``/``bt*``, ``~/pose``) assume.

    Stated at start-up because the default is an assumption about the robot: a mounting
    that is wrong bends every edge without any error. These are the parameters; the node
    replaces them with tf's mounting when ``base_frame`` is set and ``tf2_ros`` can be
    imported (:mod:`fe_fusion_vpr_ros.node.tf_mounting`, which says so itself).
    """
    mounting = config.camera_to_base
    if mounting.is_default:
        return (logging.INFO, 'camera_to_base: the default, a forward-looking camera at the base origin (optical z '
                              'forward = base x, REP 103); set camera_to_base_x.._qw for another mounting '
                              '(or base_frame with tf2_ros)')
    translation = ', '.join(f'{v:g}' for v in mounting.translation)
    rotation = ', '.join(f'{v:.4g}' for v in mounting.rotation)
    return (logging.INFO, f'camera_to_base: camera optical frame at ({translation}) m in the base frame, '
                          f'rotation (x, y, z, w) ({rotation})')
