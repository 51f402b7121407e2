"""``event_camera_msgs/EventPacket`` (and its legacy name) <-> header fields + payload.

An EventPacket carries the camera's own compact encoding (``evt3``, ``libcaer``,
``mono``, ``trigger``) as one ``uint8[]`` blob; the codec modules decode that blob. This
module only moves the envelope: it parses raw ROS 1 or CDR bytes without the generic
deserializer (the blob is viewed, not copied), reads rclpy / rosbags message objects, and
writes raw CDR for bag writers. The legacy ``event_array_msgs/msg/EventArray`` has the
same fields and wire layout.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

from msg_adapters.events._wire import WireCursor, as_byte_array, cdr_align, cdr_header
from msg_adapters.stamp import stamp_to_ns

__all__ = [
    'EVENT_PACKET_TYPES',
    'EventPacketContent',
    'decode_event_packet',
    'encode_event_packet_cdr',
    'event_packet_to_content',
]

#: Message types with the EventPacket layout (current name first, then the legacy one).
EVENT_PACKET_TYPES: tuple[str, ...] = ('event_camera_msgs/msg/EventPacket', 'event_array_msgs/msg/EventArray')


@dataclass(frozen=True)
class EventPacketContent:
    """The fields of one EventPacket; ``payload`` is a uint8 view of ``events``."""

    stamp_ns: int
    frame_id: str
    width: int
    height: int
    seq: int
    time_base: int
    encoding: str
    is_bigendian: bool
    payload: np.ndarray


def encode_event_packet_cdr(
    payload: bytes | np.ndarray, *, encoding: str, stamp_ns: int, frame_id: str, width: int,
    height: int, seq: int = 0, time_base: int = 0, is_bigendian: bool = False,
) -> bytes:
    """Serialize an ``event_camera_msgs/msg/EventPacket`` in little-endian CDR.

    ``payload`` is the encoded event blob (for example from :func:`encode_evt3`); the
    bytes equal rosbags' ``serialize_cdr`` output and go straight to a bag writer.
    """
    blob = as_byte_array(payload)
    buffer = cdr_header(stamp_ns=stamp_ns, frame_id=frame_id)
    cdr_align(buffer, 4)
    buffer += struct.pack('<II', height, width)
    cdr_align(buffer, 8)
    buffer += struct.pack('<QQ', seq, time_base)
    name = encoding.encode() + b'\x00'
    buffer += struct.pack(f'<I{len(name)}s?', len(name), name, is_bigendian)
    cdr_align(buffer, 4)
    buffer += struct.pack('<I', blob.size)
    return bytes(buffer) + blob.tobytes()


def decode_event_packet(
    data: object, *, cdr: bool = True, msgtype: str = EVENT_PACKET_TYPES[0],
) -> EventPacketContent:
    """Parse raw EventPacket bytes (CDR for ROS 2, ``cdr=False`` for ROS 1 bags)."""
    cursor = WireCursor(data, cdr=cdr, what=f'{msgtype} ({"CDR" if cdr else "ROS 1"})')
    stamp_ns, frame_id = cursor.header()
    height = cursor.scalar('I', 'height')
    width = cursor.scalar('I', 'width')
    seq = cursor.scalar('Q', 'seq')
    time_base = cursor.scalar('Q', 'time_base')
    encoding = cursor.string('encoding')
    is_bigendian = bool(cursor.scalar('B', 'is_bigendian'))
    count = cursor.scalar('I', 'events length')
    payload = cursor.take(count, f'events ({count} bytes)')
    return EventPacketContent(stamp_ns, frame_id, width, height, seq, time_base, encoding, is_bigendian, payload)


def event_packet_to_content(msg: Any) -> EventPacketContent:
    """Read an EventPacket message object (rclpy or rosbags; attributes only)."""
    return EventPacketContent(
        stamp_ns=stamp_to_ns(msg.header.stamp),
        frame_id=str(msg.header.frame_id),
        width=int(msg.width),
        height=int(msg.height),
        seq=int(msg.seq),
        time_base=int(msg.time_base),
        encoding=str(msg.encoding),
        is_bigendian=bool(msg.is_bigendian),
        payload=as_byte_array(msg.events),
    )
