"""Traverses (bags + GPS files) -> training :class:`~fe_fusion_vpr_ros.training.Samples`, cached on disk.

Each traverse is replayed through the live node's ingestion
(:func:`fe_fusion_vpr_ros.recordings.replay_bag`, the path of ``build-map``), one keyframe
per ``min_travel_m`` metres, and preprocessed once into network inputs. The sample cache
is keyed by what the samples depend on: every bag and GPS file (absolute path, size,
modification time) and GPS clock offset, the topics, the keyframe and position settings and the model's input
size and normalization, so a changed input rebuilds it and epochs never decode events
again. Training needs positions: keyframes without one are left out and counted, and a
traverse with none is an error naming it. All traverses of a run share one local ENU
frame (the first fix), so training and validation positions compare.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fe_fusion_vpr_ros.bag import BagReader
from fe_fusion_vpr_ros.network import ModelConfig
from fe_fusion_vpr_ros.pipeline import NetworkInputs, PipelineConfig
from fe_fusion_vpr_ros.recordings import (
    GeoReference,
    RecordingOptions,
    ReplayReport,
    check_overlap,
    find_topics,
    load_position_files,
    open_recording,
    replay_bag,
)
from fe_fusion_vpr_ros.training.augment import Augmentation, augmented_name
from fe_fusion_vpr_ros.training.cache import Samples, ensure_sample_cache
from fe_fusion_vpr_ros.training.errors import TrainingError
from msg_adapters import POSITION_MESSAGE_TYPES, navsatfix_to_fix

__all__ = ['Traverse', 'shared_reference', 'traverse_samples']


@dataclass(frozen=True)
class Traverse:
    """One drive: its bag, the GPS files beside it (none: a position topic) and its name in the set."""

    bag: Path
    gps: tuple[str, ...] = ()
    name: str = ''


def _file_identity(path: str | os.PathLike[str]) -> list[Any]:
    file = Path(path)
    if not file.exists():
        raise TrainingError(f'{file}: no such bag or GPS file')
    files = sorted(p for p in file.rglob('*') if p.is_file()) if file.is_dir() else [file]
    return [str(file.resolve()), [(p.name, p.stat().st_size, p.stat().st_mtime_ns) for p in files]]


def _samples(traverses: Sequence[Traverse], model: ModelConfig, config: PipelineConfig, options: RecordingOptions,
             reference: GeoReference, augmentation: Augmentation | None,
             ) -> Iterator[tuple[np.ndarray, np.ndarray, int, Any, str]]:
    inputs = NetworkInputs(model)
    for traverse in traverses:
        recording_options = dataclasses.replace(options, gps_files=traverse.gps)
        topics, ingestion = open_recording(traverse.bag, recording_options, config, reference)
        report = ReplayReport(traverse.bag)
        name = traverse.name or traverse.bag.name
        kept = 0
        for keyframe in replay_bag(traverse.bag, ingestion, topics, reference=reference, report=report):
            if keyframe.position is None:
                continue  # counted in the ingestion stats; training needs positions
            kept += 1
            yield *inputs(keyframe), keyframe.stamp_ns, keyframe.position, name
            for number, copy in enumerate(augmentation.copies_of(keyframe) if augmentation else (), start=1):
                # Right after their original, so a traverse's copies appear after it (it stays a set's first).
                yield *inputs(copy), keyframe.stamp_ns, keyframe.position, augmented_name(name, number)
        # GPS that misses every image (a wrong --gps-offset-s, say) is named before "no positions".
        check_overlap(ingestion.track, report, traverse.gps, offset_ns=ingestion.gps_offset_ns)
        if kept == 0:
            msg = (f'traverse {traverse.bag}: no keyframe has a position; training needs positions (--gps '
                   f'{traverse.bag}=FILE or a position topic)')
            raise TrainingError(msg)


def shared_reference(traverses: Sequence[Traverse], options: RecordingOptions) -> GeoReference:
    """The run's ENU frame, fixed before any cache is opened: the first fix of the first geodetic traverse."""
    reference = GeoReference()
    for traverse in traverses:
        if traverse.gps:
            load_position_files(traverse.gps, reference)
            return reference
        with BagReader(traverse.bag) as reader:
            topics = find_topics(traverse.bag, reader.topics, image=options.image_topic, events=options.event_topic,
                                 position=options.position_topic)
            if topics.position_type is None or POSITION_MESSAGE_TYPES[topics.position_type] != 'geo':
                continue
            for message in reader.messages([topics.position]):
                fix = navsatfix_to_fix(reader.deserialize(message))
                if fix is not None:
                    reference.to_enu(fix.latitude, fix.longitude, fix.altitude)
                    return reference
    return reference


def traverse_samples(cache: str | os.PathLike[str], traverses: Sequence[Traverse], model: ModelConfig,
                     config: PipelineConfig, options: RecordingOptions, reference: GeoReference, *,
                     augmentation: Augmentation | None = None) -> Samples:
    """The samples of ``traverses`` from the cache at ``cache``, built first when absent or stale.

    ``reference`` must be fixed before (:func:`shared_reference`): it is part of the cache key.
    ``augmentation`` with copies adds each traverse's perturbed copies as traverses of their
    own (:mod:`fe_fusion_vpr_ros.training.augment`), each copy right after its original.
    """
    if augmentation is not None and augmentation.copies == 0:
        augmentation = None  # no copies: the very samples (and cache key) of no augmentation
    if not traverses:
        raise TrainingError('no traverses given')
    description = {
        'traverses': [{'name': t.name or t.bag.name, 'bag': _file_identity(t.bag),
                       'gps': [_file_identity(g) for g in t.gps], 'gps_offset_ns': options.gps_offset_ns(t.bag)}
                      for t in traverses],
        'topics': {'image': options.image_topic, 'events': options.event_topic, 'position': options.position_topic},
        'ingestion': {name: getattr(config, name) for name in (
            'keyframe_interval_s', 'min_travel_m', 'max_pose_gap_s', 'window_mode', 'fixed_window_s',
            'max_latency_s', 'restart_threshold_s')},
        'enu_origin': reference.frame.to_dict() if reference.frame else None,
        'model_input': {'input': dataclasses.asdict(model.input),
                        'normalization': model.normalization.to_dict(), 'modalities': list(model.modalities)},
    }
    if augmentation is not None:
        description['augmentation'] = augmentation.to_dict()
    return ensure_sample_cache(cache, description, _samples(traverses, model, config, options, reference,
                                                            augmentation))
