"""Event-camera messages <-> numpy event arrays: every common message type, fast.

Decoded events share one layout, :data:`EVENT_DTYPE` (t int64 ns, x/y uint16, p uint8
with 1 = ON). Encoders return raw serialized message bytes that rosbags writers and
rclpy raw publishers take directly; decoders parse raw bytes with numpy (never the
generic per-object deserializer) and accept rclpy / rosbags message objects too.
"""

from __future__ import annotations

from msg_adapters.events.dtype import EVENT_DTYPE, TRIGGER_DTYPE, empty_events, make_events
from msg_adapters.events.dvs import (
    EventArrayContent,
    decode_dvs_event_array_cdr,
    decode_dvs_event_array_ros1,
    encode_dvs_event_array_cdr,
    encode_dvs_event_array_ros1,
)
from msg_adapters.events.evt3 import Evt3Decoder, encode_evt3
from msg_adapters.events.packet import EventPacketContent, decode_event_packet, encode_event_packet_cdr
from msg_adapters.events.pointcloud import (
    decode_event_pointcloud_cdr,
    encode_event_pointcloud_cdr,
    event_pointcloud_fields,
)

__all__ = [
    'EVENT_DTYPE',
    'TRIGGER_DTYPE',
    'EventArrayContent',
    'EventPacketContent',
    'Evt3Decoder',
    'decode_dvs_event_array_cdr',
    'decode_dvs_event_array_ros1',
    'decode_event_packet',
    'decode_event_pointcloud_cdr',
    'empty_events',
    'encode_dvs_event_array_cdr',
    'encode_dvs_event_array_ros1',
    'encode_event_packet_cdr',
    'encode_event_pointcloud_cdr',
    'encode_evt3',
    'event_pointcloud_fields',
    'make_events',
]
