"""One recording -> described places, through the node's ingestion: what build-map and evaluate share."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fe_fusion_vpr_ros.bag import BagReader
from fe_fusion_vpr_ros.network import DescriptorExtractor
from fe_fusion_vpr_ros.pipeline import IngestionStats, KeyframeDescriber, KeyframeIngestion, PipelineConfig
from fe_fusion_vpr_ros.recordings.describe import DescribedPlaces, describe_keyframes
from fe_fusion_vpr_ros.recordings.errors import RecordingError
from fe_fusion_vpr_ros.recordings.replay import (
    GeoReference,
    ReplayReport,
    check_overlap,
    load_position_files,
    replay_bag,
)
from fe_fusion_vpr_ros.recordings.topics import RecordingTopics, find_topics
from msg_adapters import NS_PER_S, POSITION_MESSAGE_TYPES

__all__ = ['DescribedRecording', 'RecordingOptions', 'describe_recording', 'open_recording', 'recording_thumbnails']


@dataclass(frozen=True)
class RecordingOptions:
    """How to read recordings: topics (None = found by type), GPS files beside the bags, GPS clock offsets.

    ``gps_offsets_s``: (bag, seconds) pairs; the seconds are added to the stamps of that
    bag's GPS fixes (files or a NavSatFix topic) to put them on the bag's clock, for a GPS
    logger whose clock is off (a logger 8 s behind the bag: +8).
    """

    image_topic: str | None = None
    event_topic: str | None = None
    position_topic: str | None = None
    gps_files: tuple[str, ...] = ()
    gps_offsets_s: tuple[tuple[str, float], ...] = ()

    def gps_offset_ns(self, bag: str | os.PathLike[str]) -> int:
        """The GPS clock offset of ``bag`` in ns (0 when none was given); bags compare by resolved path."""
        wanted = Path(bag).resolve()
        return next((round(seconds * NS_PER_S) for name, seconds in self.gps_offsets_s
                     if Path(name).resolve() == wanted), 0)


@dataclass(frozen=True)
class DescribedRecording:
    """The places of one recording and what reading it found."""

    described: DescribedPlaces
    topics: RecordingTopics
    report: ReplayReport
    stats: IngestionStats


def open_recording(bag: str | os.PathLike[str], options: RecordingOptions, config: PipelineConfig,
                   reference: GeoReference, *, ingestion: KeyframeIngestion | None = None,
                   ) -> tuple[RecordingTopics, KeyframeIngestion]:
    """The topics of ``bag`` and an ingestion with its position source (GPS files win over a topic).

    ``ingestion``: one to continue instead (several bags replayed as one run, as
    ``run-bag`` does); it keeps the position source the first bag gave it, so the GPS
    files are read once. The ingestion takes this bag's GPS clock offset
    (:meth:`RecordingOptions.gps_offset_ns`); an offset for a bag without GPS is an error.
    """
    with BagReader(bag) as reader:
        topics = find_topics(Path(bag), reader.topics, image=options.image_topic, events=options.event_topic,
                             position=options.position_topic, use_position_topic=not options.gps_files)
    offset = options.gps_offset_ns(bag)
    geodetic = topics.position_type is not None and POSITION_MESSAGE_TYPES[topics.position_type] == 'geo'
    if offset and not (options.gps_files or geodetic):
        where = f'its positions come from {topics.position} ({topics.position_type})' if topics.position else (
            'it has no GPS files and no NavSatFix topic')
        msg = f'--gps-offset-s {bag}={offset / NS_PER_S:g}: {where}; a GPS offset needs GPS fixes'
        raise RecordingError(msg)
    if ingestion is None:
        track = load_position_files(options.gps_files, reference)
        ingestion = KeyframeIngestion(config, track=track, live_poses=topics.position is not None)
    ingestion.set_gps_offset(offset)  # per bag: run-bag continues one ingestion over several
    return topics, ingestion


def describe_recording(bag: str | os.PathLike[str], extractor: DescriptorExtractor, config: PipelineConfig,
                       options: RecordingOptions, reference: GeoReference, *, batch_size: int = 8,
                       progress: bool = False, thumbnails: bool = False) -> DescribedRecording:
    """Replay ``bag`` through a :class:`KeyframeIngestion` and describe its keyframes in batches.

    With ``config.verify`` (the default) each place also gets its verification features;
    with ``thumbnails``, its SAD-baseline thumbnail.
    """
    topics, ingestion = open_recording(bag, options, config, reference)
    report = ReplayReport(Path(bag))
    keyframes = replay_bag(bag, ingestion, topics, reference=reference, report=report)
    described = describe_keyframes(keyframes, extractor, source_bag=str(bag), topic=topics.image,
                                   sequence=Path(bag).name, frame=reference.frame, batch_size=batch_size,
                                   progress=progress, features=config.verify, thumbnails=thumbnails)
    check_overlap(ingestion.track, report, options.gps_files, offset_ns=ingestion.gps_offset_ns)
    return DescribedRecording(described, topics, report, ingestion.stats)


def recording_thumbnails(bag: str | os.PathLike[str], config: PipelineConfig, options: RecordingOptions,
                         reference: GeoReference) -> dict[int, np.ndarray]:
    """The SAD thumbnails of ``bag``'s keyframes by stamp, without the network (for a map built without them).

    The keyframes are those ``build-map`` keeps with the same ``config``, so their stamps
    are the map's place stamps for this bag.
    """
    topics, ingestion = open_recording(bag, options, config, reference)
    return {keyframe.stamp_ns: KeyframeDescriber.thumbnail(keyframe)
            for keyframe in replay_bag(bag, ingestion, topics, reference=reference)}
