"""``dvs_msgs/EventArray`` and ``prophesee_event_msgs/EventArray`` <-> numpy, fast.

These messages carry one sub-message per event (x, y, a full time stamp, polarity), which
generic deserializers turn into one Python object per event: far too slow for millions of
events per second. Here the serialized bytes are viewed as a numpy record array instead:
ROS 1 packs each event in 13 bytes; ROS 2 CDR aligns the time stamp, so after the first
event (13 bytes + 1 pad) every event takes 16 bytes. Both message packages share this
layout, so one codec serves both. Event time stamps are ROS times already (the drivers
stamp each event), so decoded times need no further time policy.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

from msg_adapters.errors import MessageAdapterError
from msg_adapters.events._wire import WireCursor, cdr_align, cdr_header, ros1_header
from msg_adapters.events.dtype import EVENT_DTYPE, as_events
from msg_adapters.stamp import NS_PER_S, stamp_to_ns

__all__ = [
    'DVS_ARRAY_TYPES',
    'EventArrayContent',
    'decode_dvs_event_array_cdr',
    'decode_dvs_event_array_ros1',
    'dvs_event_array_to_content',
    'encode_dvs_event_array_cdr',
    'encode_dvs_event_array_ros1',
]

#: Message types with the dvs ``EventArray`` layout.
DVS_ARRAY_TYPES: tuple[str, ...] = ('dvs_msgs/msg/EventArray', 'prophesee_event_msgs/msg/EventArray')



def _event_record(order: str, *, time_offset: int, itemsize: int) -> np.dtype:
    return np.dtype({
        'names': ['x', 'y', 'sec', 'nsec', 'p'],
        'formats': [f'{order}u2', f'{order}u2', f'{order}i4', f'{order}u4', 'u1'],
        'offsets': [0, 2, time_offset, time_offset + 4, time_offset + 8],
        'itemsize': itemsize,
    })


_ROS1_EVENT = np.dtype({
    'names': ['x', 'y', 'sec', 'nsec', 'p'],
    'formats': ['<u2', '<u2', '<u4', '<u4', 'u1'],
    'offsets': [0, 2, 4, 8, 12],
    'itemsize': 13,
})
_CDR_STRIDE = 16  # every event after the first: x, y, 2 pad, sec, nsec, polarity, 1 pad


def _cdr_event_views(buffer: object, start: int, count: int, order: str) -> list[np.ndarray]:
    """Record views of the first CDR event and of the 16-byte-strided ones after it."""
    if count == 0:
        return []
    views = [np.ndarray(1, dtype=_event_record(order, time_offset=4, itemsize=13), buffer=buffer, offset=start)]
    if count > 1:
        views.append(np.ndarray(
            count - 1, dtype=_event_record(order, time_offset=6, itemsize=15), buffer=buffer,
            offset=start + 14, strides=(_CDR_STRIDE,),
        ))
    return views


@dataclass(frozen=True)
class EventArrayContent:
    """A decoded event array message: header fields plus events in :data:`EVENT_DTYPE`.

    ``invalid_events`` counts the message's events that were dropped as malformed (point
    clouds: non-finite or out-of-range fields); the stream decoder adds them to
    :attr:`~msg_adapters.events.decoder.DecoderStats.invalid_events`.
    """

    stamp_ns: int
    frame_id: str
    width: int
    height: int
    events: np.ndarray
    invalid_events: int = 0


def _to_events(records: list[np.ndarray]) -> np.ndarray:
    count = sum(part.size for part in records)
    events = np.empty(count, dtype=EVENT_DTYPE)
    start = 0
    for part in records:
        stop = start + part.size
        view = events[start:stop]
        times = view['t']
        np.multiply(part['sec'], NS_PER_S, out=times, dtype=np.int64)  # no temporaries: 2 passes
        np.add(times, part['nsec'], out=times)
        view['x'] = part['x']
        view['y'] = part['y']
        np.not_equal(part['p'], 0, out=view['p'], casting='unsafe')
        start = stop
    return events


def _split_times(events: np.ndarray, *, what: str, unsigned: bool) -> tuple[np.ndarray, np.ndarray]:
    sec, nsec = np.divmod(events['t'], NS_PER_S)
    low, high = (0, 2**32) if unsigned else (-(2**31), 2**31)
    if sec.size and (sec.min() < low or sec.max() >= high):
        kind = 'unsigned' if unsigned else 'signed'
        msg = f'{what}: event times must fit {kind} 32-bit seconds; got {events["t"].min()}..'
        msg += f'{events["t"].max()} ns'
        raise MessageAdapterError(msg)
    return sec, nsec


def encode_dvs_event_array_ros1(
    events: np.ndarray, *, stamp_ns: int, frame_id: str, width: int, height: int, seq: int = 0,
) -> bytes:
    """Serialize events as a ROS 1 ``dvs_msgs/EventArray`` (13 packed bytes per event).

    The result is what rosbags' ``serialize_ros1`` writes and what a ROS 1 bag writer
    takes as message data. ``prophesee_event_msgs/EventArray`` has the same bytes.
    """
    events = as_events(events)
    sec, nsec = _split_times(events, what='dvs_msgs/EventArray (ROS 1)', unsigned=True)
    prefix = ros1_header(seq=seq, stamp_ns=stamp_ns, frame_id=frame_id)
    prefix += struct.pack('<III', height, width, events.size)
    records = np.empty(events.size, dtype=_ROS1_EVENT)
    records['x'], records['y'], records['sec'], records['nsec'] = events['x'], events['y'], sec, nsec
    records['p'] = events['p'] != 0
    return bytes(prefix) + records.tobytes()


def encode_dvs_event_array_cdr(
    events: np.ndarray, *, stamp_ns: int, frame_id: str, width: int, height: int,
) -> bytes:
    """Serialize events as a ROS 2 ``dvs_msgs/msg/EventArray`` in little-endian CDR.

    The result is what rosbags' ``serialize_cdr`` writes and what a ROS 2 bag writer or
    an rclpy raw publisher takes as message data.
    """
    events = as_events(events)
    sec, nsec = _split_times(events, what='dvs_msgs/msg/EventArray (CDR)', unsigned=False)
    buffer = cdr_header(stamp_ns=stamp_ns, frame_id=frame_id)
    cdr_align(buffer, 4)
    buffer += struct.pack('<III', height, width, events.size)
    start = len(buffer)
    count = events.size
    size = 0 if count == 0 else 13 + (count - 1) * _CDR_STRIDE
    body = bytearray(start + size)
    body[:start] = buffer
    views = _cdr_event_views(body, start, count, '<')
    for view, part in zip(views, (slice(0, 1), slice(1, None))[:len(views)], strict=True):
        view['x'], view['y'] = events['x'][part], events['y'][part]
        view['sec'], view['nsec'] = sec[part], nsec[part]
        view['p'] = events['p'][part] != 0
    return bytes(body)


def _check_end(cursor: WireCursor) -> None:
    if cursor.offset != cursor.data.size and cursor.data.size - cursor.offset >= 4:
        extra = cursor.data.size - cursor.offset
        msg = f'{cursor.what}: {extra} bytes after the last event; the event count or type is wrong'
        raise MessageAdapterError(msg)


def _decode(data: object, *, cdr: bool, msgtype: str) -> EventArrayContent:
    cursor = WireCursor(data, cdr=cdr, what=f'{msgtype} ({"CDR" if cdr else "ROS 1"})')
    stamp_ns, frame_id = cursor.header()
    height = cursor.scalar('I', 'height')
    width = cursor.scalar('I', 'width')
    count = cursor.scalar('I', 'events length')
    if cdr:
        raw = cursor.take(0 if count == 0 else 13 + (count - 1) * _CDR_STRIDE, f'events ({count} events)')
        parts = _cdr_event_views(raw, 0, count, cursor.order)
    else:
        parts = [np.frombuffer(cursor.take(count * _ROS1_EVENT.itemsize, f'events ({count} x 13 bytes)'),
                               dtype=_ROS1_EVENT)]
    _check_end(cursor)
    return EventArrayContent(stamp_ns, frame_id, width, height, _to_events(parts))


def decode_dvs_event_array_ros1(data: object, *, msgtype: str = 'dvs_msgs/msg/EventArray') -> EventArrayContent:
    """Parse a ROS 1 serialized dvs / prophesee ``EventArray`` with numpy."""
    return _decode(data, cdr=False, msgtype=msgtype)


def decode_dvs_event_array_cdr(data: object, *, msgtype: str = 'dvs_msgs/msg/EventArray') -> EventArrayContent:
    """Parse a CDR serialized (ROS 2) dvs / prophesee ``EventArray`` with numpy."""
    return _decode(data, cdr=True, msgtype=msgtype)


def dvs_event_array_to_content(msg: Any) -> EventArrayContent:
    """Convert a dvs / prophesee ``EventArray`` message object (rclpy or rosbags).

    Object messages already hold one Python object per event, so this reads attributes
    per event; prefer the raw-bytes decoders (rclpy ``raw=True`` subscriptions, bags).
    """
    items = list(msg.events)
    count = len(items)
    events = np.empty(count, dtype=EVENT_DTYPE)
    events['x'] = np.fromiter((item.x for item in items), dtype=np.int64, count=count)
    events['y'] = np.fromiter((item.y for item in items), dtype=np.int64, count=count)
    events['t'] = np.fromiter((stamp_to_ns(item.ts, 'events[].ts') for item in items), dtype=np.int64, count=count)
    events['p'] = np.fromiter((bool(item.polarity) for item in items), dtype=bool, count=count)
    header = msg.header
    return EventArrayContent(
        stamp_to_ns(header.stamp), str(header.frame_id), int(msg.width), int(msg.height), events,
    )
