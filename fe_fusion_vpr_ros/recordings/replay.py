"""Recordings -> keyframes through the node's own ingestion (ROS-free).

:func:`replay_bag` reads one bag in log order (never whole) and drives a
:class:`~fe_fusion_vpr_ros.pipeline.KeyframeIngestion` exactly as ``vpr_node`` drives it
from DDS: images through :func:`msg_adapters.message_to_gray`, event messages as their
raw bytes, poses through :mod:`msg_adapters.positions`, with the bag's log time as the
clock. Positions come from a topic (``NavSatFix`` converted into the map's ENU frame,
``Odometry``, ``PoseStamped``) or from GPS files beside the bags (NMEA 0183 or CSV,
:func:`load_position_files`). A bad message is counted by the ingestion and skipped; a bag
that ends in a damaged chunk is read up to there and the report says where it stopped.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fe_fusion_vpr_ros.bag import BagReader
from fe_fusion_vpr_ros.bag.reader import BagMessage
from fe_fusion_vpr_ros.errors import FeFusionVprError
from fe_fusion_vpr_ros.pipeline import Keyframe, KeyframeIngestion
from fe_fusion_vpr_ros.pipeline.map_frames import built_frame
from fe_fusion_vpr_ros.positions import LocalEnuFrame, PositionTrack, geo_track, read_nmea, read_position_csv
from fe_fusion_vpr_ros.recordings.errors import RecordingError
from fe_fusion_vpr_ros.recordings.topics import RecordingTopics
from msg_adapters import (
    NS_PER_S,
    POSITION_MESSAGE_TYPES,
    message_to_gray,
    navsatfix_to_fix,
    pose_message_to_pose,
    stamp_to_ns,
)

__all__ = ['GeoReference', 'ReplayReport', 'check_overlap', 'load_position_files', 'replay_bag']


class GeoReference:
    """The map's local ENU frame: a loaded map's, or set by the first geodetic fix seen."""

    def __init__(self, frame: LocalEnuFrame | None = None) -> None:
        self.frame = frame

    @classmethod
    def of_map(cls, reference_frame: dict[str, Any]) -> GeoReference:
        """The frame a place database's manifest records (``PlaceDatabase.reference_frame``)."""
        origin = reference_frame.get('enu_origin')
        return cls(LocalEnuFrame.from_dict(origin) if origin else None)

    def as_map_frame(self, previous: dict[str, Any], position_frames: Mapping[str, str] | None = None,
                     *, persistent: frozenset[str] = frozenset()) -> dict[str, Any]:
        """What a map built in this frame records: ``enu`` with its origin, else the bags' pose frame.

        ``position_frames``: each bag's pose-topic ``header.frame_id`` (empty: none); without
        GPS the map records that frame (:func:`~fe_fusion_vpr_ros.pipeline.map_frames.built_frame`:
        a session frame with the bags as its session, bags in two frames refused), else the
        previous frame, else ``map``.
        """
        if self.frame is None:
            return {**built_frame(previous, position_frames or {}, persistent=persistent), 'enu_origin': None}
        return {'frame_id': 'enu', 'enu_origin': self.frame.to_dict()}

    def to_enu(self, latitude: Any, longitude: Any, altitude: Any) -> np.ndarray:
        """(N, 3) ENU metres of geodetic fixes (a NaN altitude counts as the origin's)."""
        latitude, longitude, altitude = (np.atleast_1d(np.asarray(v, dtype=np.float64))
                                         for v in (latitude, longitude, altitude))
        if self.frame is None:
            self.frame = LocalEnuFrame(float(latitude[0]), float(longitude[0]),
                                       float(np.nan_to_num(altitude[0])))
        return self.frame.to_enu(latitude, longitude, np.where(np.isfinite(altitude), altitude, self.frame.altitude))


def load_position_files(paths: Sequence[str | os.PathLike[str]], reference: GeoReference) -> PositionTrack | None:
    """One track of every GPS file (``.csv``: a position CSV; anything else: NMEA 0183), in the map's frame."""
    if not paths:
        return None
    stamps, positions = [], []
    for path in map(Path, paths):
        if path.suffix.lower() == '.csv':
            track, frame = read_position_csv(path, reference.frame)
            reference.frame = reference.frame or frame
        else:
            fixes = read_nmea(path)
            track, frame = geo_track(fixes.stamps_ns, fixes.latitude, fixes.longitude, fixes.altitude,
                                     reference.frame)
            reference.frame = frame
        stamps.append(track.stamps_ns)
        positions.append(track.positions)
    return PositionTrack(np.concatenate(stamps), np.concatenate(positions))


@dataclass
class ReplayReport:
    """What one replay read: messages per role, fixes without a fix, and where a damaged bag stopped."""

    bag: Path
    messages: dict[str, int] = field(default_factory=lambda: {'images': 0, 'events': 0, 'odometry': 0})
    no_fix: int = 0
    first_image_ns: int | None = None
    last_image_ns: int | None = None
    last_log_ns: int | None = None  # log time of the last message read
    first_fix_ns: int | None = None  # stamps of the first and last fix of a NavSatFix topic
    last_fix_ns: int | None = None
    position_frame: str = ''  # header.frame_id of the first pose message (a pose topic's positions)
    stopped: str | None = None  # None: read to the end


def _roles(topics: RecordingTopics) -> dict[str, str]:
    roles = {topics.image: 'images', topics.events: 'events'}
    if topics.position:
        roles[topics.position] = 'odometry'
    return roles


def replay_bag(path: str | os.PathLike[str], ingestion: KeyframeIngestion, topics: RecordingTopics, *,
               reference: GeoReference, report: ReplayReport | None = None) -> Iterator[Keyframe]:
    """Yield the keyframes of one bag, oldest first (see the module docstring)."""
    report = report or ReplayReport(Path(path))
    roles = _roles(topics)
    geodetic = topics.position_type is not None and POSITION_MESSAGE_TYPES[topics.position_type] == 'geo'
    with BagReader(path) as reader:
        messages = reader.messages(list(roles))
        while True:
            try:
                message = next(messages)
            except StopIteration:
                break
            except Exception as err:  # rosbags raises many types on a damaged chunk: keep what was read
                # The log time says where in the recording the readable part ends.
                where = f', the last logged at {report.last_log_ns} ns' if report.last_log_ns is not None else ''
                report.stopped = (f'stopped after {sum(report.messages.values())} messages{where}'
                                  f' ({type(err).__name__}: {err})')
                break
            report.last_log_ns = message.timestamp_ns
            role = roles[message.topic]
            report.messages[role] += 1
            try:
                with ingestion.ingesting(role):
                    keyframes = _ingest(reader, ingestion, message, role, geodetic, reference, report)
            except FeFusionVprError:
                continue  # counted by the ingestion; the summary reports the count
            yield from keyframes
        yield from ingestion.flush()


def _ingest(reader: BagReader, ingestion: KeyframeIngestion, message: BagMessage, role: str, geodetic: bool,
            reference: GeoReference, report: ReplayReport) -> list[Keyframe]:
    now = message.timestamp_ns
    if role == 'events':
        return ingestion.add_events(message.data, message.msgtype, message.serialization, now_ns=now)
    decoded = reader.deserialize(message)
    if role == 'images':
        stamp = stamp_to_ns(decoded.header.stamp, f'{message.topic} header.stamp')
        report.first_image_ns = stamp if report.first_image_ns is None else report.first_image_ns
        report.last_image_ns = stamp
        return ingestion.add_image(message_to_gray(decoded, max_pixels=ingestion.config.max_image_pixels), stamp,
                                   now_ns=now)
    if geodetic:
        fix = navsatfix_to_fix(decoded)
        if fix is None:
            report.no_fix += 1
            return []
        report.first_fix_ns = fix.stamp_ns if report.first_fix_ns is None else report.first_fix_ns
        report.last_fix_ns = fix.stamp_ns
        position = reference.to_enu(fix.latitude, fix.longitude, fix.altitude)[0]
        return ingestion.add_pose(fix.stamp_ns, tuple(position.tolist()), None)
    pose = pose_message_to_pose(decoded)
    report.position_frame = report.position_frame or pose.frame_id
    return ingestion.add_pose(pose.stamp_ns, pose.position, pose.orientation)


def check_overlap(track: PositionTrack | None, report: ReplayReport, files: Sequence[str | os.PathLike[str]], *,
                  offset_ns: int = 0) -> None:
    """Raise :class:`RecordingError` when a replayed bag's GPS does not cover any of its images.

    GPS files are checked always; a NavSatFix topic when a GPS clock offset (``offset_ns``,
    added to the fix stamps) was given, since an offset that moves every fix off the
    images leaves the keyframes without positions.
    """
    if report.first_image_ns is None:
        return
    if track is not None:
        start, end = track.span
        source = f'GPS files {", ".join(map(str, files))} cover {start} .. {end} ns (UTC)'
    elif offset_ns and report.first_fix_ns is not None:
        start, end = report.first_fix_ns, report.last_fix_ns
        source = f'the GPS fixes of bag {report.bag} cover {start} .. {end} ns'
    else:
        return
    start, end = start + offset_ns, end + offset_ns
    if end < report.first_image_ns or start > report.last_image_ns:
        shifted = (f', {start} .. {end} ns with --gps-offset-s {report.bag}={offset_ns / NS_PER_S:g},'
                   if offset_ns else '')
        msg = (f'{source}{shifted} which does not overlap bag {report.bag} ({report.first_image_ns} .. '
               f'{report.last_image_ns} ns)')
        raise RecordingError(msg)
