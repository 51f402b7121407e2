"""Write a simulated traverse as a Brisbane-Event-VPR-style bag plus a ground-truth manifest.

Topics: ``/dvs/image_raw`` (sensor_msgs/Image mono8 at the frame rate), ``/dvs/events``
(dvs_msgs/EventArray packets of 1 ms, or event_camera_msgs/EventPacket with EVT 3.0
payloads), ``/gps/fix`` (sensor_msgs/NavSatFix) and ``/ground_truth/pose``
(geometry_msgs/PoseStamped in the metric ``map`` frame, one per frame stamp). Event
payloads are serialized by the numpy encoders of :mod:`msg_adapters`; the other
messages through the bag's typestore. Event encodings are a registry keyed by name.

Next to each bag, ``NAME.manifest.json`` records the seeds, condition, route length,
topics, camera intrinsics and the metric frame (``map``: ENU metres around the geodetic
origin) so that database builders and evaluators find the ground truth without parsing
names. Bag and manifest are both written atomically.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fe_fusion_vpr_ros.atomic import atomic_write_text
from fe_fusion_vpr_ros.bag.writer import BagWriter, bag_format
from fe_fusion_vpr_ros.sim.errors import SimulationError
from fe_fusion_vpr_ros.sim.traverse import SimulatedFrame, TraverseSimulation
from msg_adapters import (
    encode_dvs_event_array_cdr,
    encode_dvs_event_array_ros1,
    encode_event_packet_cdr,
    encode_evt3,
    image_fields,
)
from msg_adapters.registry import lookup

__all__ = ['EVENT_ENCODINGS', 'MANIFEST_SUFFIX', 'TOPICS', 'EventEncoding', 'TraverseRecord', 'bag_name',
           'manifest_path', 'write_traverse_bag']

MANIFEST_SUFFIX = '.manifest.json'
_PACKET_NS = 1_000_000
_MANIFEST_VERSION = 1

#: Topic -> message type for the dvs encoding (``/dvs/events`` changes with the encoding).
TOPICS: dict[str, str] = {
    '/dvs/image_raw': 'sensor_msgs/msg/Image',
    '/dvs/events': 'dvs_msgs/msg/EventArray',
    '/gps/fix': 'sensor_msgs/msg/NavSatFix',
    '/ground_truth/pose': 'geometry_msgs/msg/PoseStamped',
}


@dataclass(frozen=True)
class TraverseRecord:
    """What :func:`write_traverse_bag` wrote."""

    bag: Path
    manifest: Path
    frames: int
    events: int
    event_packets: int
    gps_fixes: int
    duration_s: float


class _EventStream:
    """Per-bag state of the ``/dvs/events`` stream: sensor geometry, start time, sequence."""

    def __init__(self, bag: BagWriter, *, frame_id: str, width: int, height: int, start_ns: int) -> None:
        self.bag, self.frame_id, self.width, self.height, self.start_ns = bag, frame_id, width, height, start_ns
        self.seq = 0

    def size(self) -> dict[str, Any]:
        return {'frame_id': self.frame_id, 'width': self.width, 'height': self.height}


def _dvs_array(events: np.ndarray, stamp_ns: int, stream: _EventStream) -> bytes:
    """dvs_msgs/EventArray: per-event ROS times, stamped at the end of the packet window."""
    if stream.bag.serialization == 'cdr':
        return encode_dvs_event_array_cdr(events, stamp_ns=stamp_ns, **stream.size())
    return encode_dvs_event_array_ros1(events, stamp_ns=stamp_ns, seq=stream.seq, **stream.size())


def _evt3_packet(events: np.ndarray, stamp_ns: int, stream: _EventStream) -> bytes:
    """event_camera_msgs/EventPacket with EVT 3.0: events carry sensor time (us since the
    camera started) and header.stamp is the host time of the packet's first event, so the
    decoders' sensor -> ROS offset is the traverse start."""
    sensor = events.copy()
    sensor['t'] -= stream.start_ns
    payload = encode_evt3(sensor)
    header_stamp = int(events['t'][0]) if len(events) else stamp_ns
    if stream.bag.serialization == 'cdr':
        return encode_event_packet_cdr(payload, encoding='evt3', stamp_ns=header_stamp, seq=stream.seq,
                                       **stream.size())
    types = stream.bag.typestore.types  # ROS 1: no numpy encoder for the packet frame; the blob is a memcpy
    message = types['event_camera_msgs/msg/EventPacket'](
        header=_header(types, header_stamp, stream.frame_id, stream.seq), height=stream.height,
        width=stream.width, seq=stream.seq, time_base=0, encoding='evt3', is_bigendian=False,
        events=np.frombuffer(payload, dtype=np.uint8))
    return stream.bag.serialize(message, 'event_camera_msgs/msg/EventPacket')


@dataclass(frozen=True)
class EventEncoding:
    """How ``/dvs/events`` is written for one ``--event-encoding``."""

    msgtype: str
    serialize: Callable[[np.ndarray, int, _EventStream], bytes]


#: Event encoding name -> message type and serializer of ``/dvs/events``.
EVENT_ENCODINGS: dict[str, EventEncoding] = {
    'dvs': EventEncoding('dvs_msgs/msg/EventArray', _dvs_array),
    'evt3': EventEncoding('event_camera_msgs/msg/EventPacket', _evt3_packet),
}


def _header(types: Any, stamp_ns: int, frame_id: str, seq: int = 0) -> Any:
    stamp = types['builtin_interfaces/msg/Time'](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
    header_type = types['std_msgs/msg/Header']
    if 'seq' in header_type.__dataclass_fields__:
        return header_type(seq=seq, stamp=stamp, frame_id=frame_id)
    return header_type(stamp=stamp, frame_id=frame_id)


def _yaw_quaternion(types: Any, yaw: float) -> Any:
    return types['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=float(np.sin(yaw / 2)), w=float(np.cos(yaw / 2)))


def bag_name(world_seed: int, condition: str, traverse_seed: int, fmt: str) -> str:
    """File name of a traverse's bag, e.g. ``world7_sunset_t2`` (``.bag`` for ROS 1)."""
    return f'world{world_seed}_{condition}_t{traverse_seed}{bag_format(fmt).suffix}'


def manifest_path(bag: Path) -> Path:
    """The JSON manifest written beside a simulated bag (camera intrinsics, topics, frames)."""
    stem = bag.name[:-len('.bag')] if bag.name.endswith('.bag') else bag.name
    return bag.with_name(stem + MANIFEST_SUFFIX)


def _manifest(sim: TraverseSimulation, bag: Path, fmt: str, encoding: str, counts: dict[str, Any]) -> dict:
    cfg, origin = sim.config, sim.config.gps.origin
    topics = dict(TOPICS) | {'/dvs/events': EVENT_ENCODINGS[encoding].msgtype}
    return {
        'format_version': _MANIFEST_VERSION,
        'generator': 'fe_fusion_vpr_ros.sim',
        'bag': bag.name,
        'bag_format': fmt,
        'event_encoding': encoding,
        'world_seed': sim.world_seed,
        'traverse_seed': sim.traverse_seed,
        'condition': sim.condition.name,
        'condition_settings': dataclasses.asdict(sim.condition),
        'route_length_m': sim.world.route_length,
        'topics': topics,
        'camera': {**cfg.camera.intrinsics(), 'frame_id': cfg.camera.frame_id,
                   'mount_height_m': cfg.camera.mount_height_m, 'frame_rate_hz': cfg.frame_rate_hz},
        'pose_frame': {
            'frame_id': 'map',
            'convention': 'ENU metres (x east, y north, z up); pose of the camera body '
                          '(x forward, y left, z up); /ground_truth/pose at every image stamp',
            'origin': {'latitude_deg': origin.latitude_deg, 'longitude_deg': origin.longitude_deg,
                       'altitude_m': origin.altitude_m},
        },
        'gps': {'rate_hz': cfg.gps.rate_hz, 'horizontal_std_m': sim.gps_fixes.horizontal_std_m},
        'stops_s': [list(stop) for stop in sim.trajectory.stops],
        'low_texture_stretches_m': sim.world.low_texture_stretches.tolist(),
        'start_ns': sim.start_ns,
        **counts,
    }


def write_traverse_bag(simulation: TraverseSimulation, out_dir: str | os.PathLike[str], *, fmt: str = 'mcap',
                       event_encoding: str = 'dvs', overwrite: bool = False,
                       on_frame: Callable[[SimulatedFrame], None] | None = None) -> TraverseRecord:
    """Simulate ``simulation`` and write it as a bag (plus manifest) into ``out_dir``."""
    encoding = lookup(EVENT_ENCODINGS, event_encoding, what='event encoding', error=SimulationError)
    sim, cam = simulation, simulation.config.camera
    path = Path(out_dir) / bag_name(sim.world_seed, sim.condition.name, sim.traverse_seed, fmt)
    counts = {'frames': 0, 'events': 0, 'event_packets': 0, 'gps_fixes': 0}
    with BagWriter(path, fmt, overwrite=overwrite) as bag:
        types = bag.typestore.types
        topics = dict(TOPICS) | {'/dvs/events': encoding.msgtype}
        conns = {topic: bag.add_topic(topic, msgtype) for topic, msgtype in topics.items()}
        stream = _EventStream(bag, frame_id=cam.frame_id, width=cam.width, height=cam.height, start_ns=sim.start_ns)
        status = types['sensor_msgs/msg/NavSatStatus'](status=0, service=1)  # STATUS_FIX, SERVICE_GPS
        variance = [sim.gps_fixes.horizontal_std_m ** 2, sim.gps_fixes.horizontal_std_m ** 2,
                    sim.gps_fixes.vertical_std_m ** 2]
        covariance = np.diag(variance).ravel().astype(np.float64)
        for frame in sim:
            events = frame.events
            if len(events):
                window = events['t'] // _PACKET_NS
                cuts = np.flatnonzero(np.diff(window)) + 1
                for chunk in np.split(events, cuts):
                    stamp = int((chunk['t'][-1] // _PACKET_NS + 1) * _PACKET_NS)
                    stamp = min(stamp, frame.stamp_ns)
                    stream.seq += 1
                    bag.write(conns['/dvs/events'], stamp, encoding.serialize(chunk, stamp, stream))
                    counts['event_packets'] += 1
                counts['events'] += len(events)
            for row in frame.gps:
                stamp = int(row['stamp_ns'])
                fix = types['sensor_msgs/msg/NavSatFix'](
                    header=_header(types, stamp, 'gps'), status=status, latitude=float(row['latitude']),
                    longitude=float(row['longitude']), altitude=float(row['altitude']),
                    position_covariance=covariance, position_covariance_type=2)  # COVARIANCE_TYPE_DIAGONAL_KNOWN
                bag.write_message(conns['/gps/fix'], stamp, fix)
                counts['gps_fixes'] += 1
            image = types['sensor_msgs/msg/Image'](
                header=_header(types, frame.stamp_ns, cam.frame_id, frame.index), **image_fields(frame.image, 'mono8'))
            bag.write_message(conns['/dvs/image_raw'], frame.stamp_ns, image)
            point = types['geometry_msgs/msg/Point'](x=frame.x, y=frame.y, z=frame.z)
            pose = types['geometry_msgs/msg/PoseStamped'](
                header=_header(types, frame.stamp_ns, 'map', frame.index),
                pose=types['geometry_msgs/msg/Pose'](position=point, orientation=_yaw_quaternion(types, frame.heading)))
            bag.write_message(conns['/ground_truth/pose'], frame.stamp_ns, pose)
            counts['frames'] += 1
            if on_frame is not None:
                on_frame(frame)
    duration = (counts['frames'] - 1) / sim.config.frame_rate_hz if counts['frames'] else 0.0
    manifest = manifest_path(path)
    content = _manifest(sim, path, fmt, event_encoding, counts | {'duration_s': duration})
    atomic_write_text(manifest, json.dumps(content, indent=2) + '\n')
    return TraverseRecord(bag=path, manifest=manifest, duration_s=duration, **counts)
