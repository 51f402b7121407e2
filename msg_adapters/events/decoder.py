"""One entry point for every event message: :class:`EventStreamDecoder`.

A node or bag tool does not know in advance which driver produced its events, so the
decoder dispatches on the message type (registries, not if-chains) and, for
EventPackets, on the ``encoding`` field. One decoder instance serves one stream (topic):
codecs keep state across packets (EVT 3.0 time), and the decoder checks the whole
stream: events outside the sensor or older than the newest event so far are counted and
skipped, never passed on silently; a jump back of ``header.stamp`` or of event time by
more than ``restart_threshold_ns`` (a bag played again, a camera restart) resets the
stream instead. Times are sensor time;
:mod:`msg_adapters.events.time_policy` maps them to ROS time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any, Protocol

import numpy as np

from msg_adapters.errors import MessageAdapterError
from msg_adapters.events.dtype import empty_triggers
from msg_adapters.events.dvs import (
    DVS_ARRAY_TYPES,
    EventArrayContent,
    decode_dvs_event_array_cdr,
    decode_dvs_event_array_ros1,
    dvs_event_array_to_content,
)
from msg_adapters.events.evt3 import Evt3Decoder
from msg_adapters.events.libcaer import LibcaerCmpDecoder, LibcaerDecoder
from msg_adapters.events.mono import MonoDecoder, TriggerDecoder
from msg_adapters.events.packet import (
    EVENT_PACKET_TYPES,
    EventPacketContent,
    decode_event_packet,
    event_packet_to_content,
)
from msg_adapters.events.pointcloud import (
    POINTCLOUD_TYPE,
    decode_event_pointcloud,
    event_pointcloud_to_content,
)

__all__ = [
    'PACKET_CODECS',
    'SUPPORTED_MESSAGE_TYPES',
    'DecoderStats',
    'EventStreamDecoder',
    'MessageHeader',
    'PacketCodec',
    'message_type_name',
]


class PacketCodec(Protocol):
    """A stateful decoder of one EventPacket encoding."""

    def decode(self, payload: np.ndarray, *, time_base: int) -> tuple[np.ndarray, np.ndarray]: ...

    def reset(self) -> None: ...


#: EventPacket ``encoding`` -> codec factory.
PACKET_CODECS: dict[str, Callable[[], PacketCodec]] = {
    'evt3': Evt3Decoder,
    'libcaer': LibcaerDecoder,
    'libcaer_cmp': LibcaerCmpDecoder,
    'mono': MonoDecoder,
    'trigger': TriggerDecoder,
}

#: Encodings whose sensor time already counts from the Unix epoch on the host clock.
_EPOCH_TIME_ENCODINGS = frozenset({'libcaer', 'libcaer_cmp'})

_Content = EventArrayContent | EventPacketContent
_OBJECT_PARSERS: dict[str, Callable[[Any], _Content]] = {
    **dict.fromkeys(EVENT_PACKET_TYPES, event_packet_to_content),
    **dict.fromkeys(DVS_ARRAY_TYPES, dvs_event_array_to_content),
    POINTCLOUD_TYPE: event_pointcloud_to_content,
}
_RAW_PARSERS: dict[tuple[str, str], Callable[[Any], _Content]] = {
    **{(name, 'cdr'): partial(decode_event_packet, cdr=True, msgtype=name) for name in EVENT_PACKET_TYPES},
    **{(name, 'ros1'): partial(decode_event_packet, cdr=False, msgtype=name) for name in EVENT_PACKET_TYPES},
    **{(name, 'cdr'): partial(decode_dvs_event_array_cdr, msgtype=name) for name in DVS_ARRAY_TYPES},
    **{(name, 'ros1'): partial(decode_dvs_event_array_ros1, msgtype=name) for name in DVS_ARRAY_TYPES},
    (POINTCLOUD_TYPE, 'cdr'): decode_event_pointcloud,
    (POINTCLOUD_TYPE, 'ros1'): partial(decode_event_pointcloud, cdr=False),
}

#: Every message type the decoder accepts.
SUPPORTED_MESSAGE_TYPES: tuple[str, ...] = tuple(sorted(_OBJECT_PARSERS))


def message_type_name(msg: Any) -> str:
    """``pkg/msg/Name`` of an rclpy or rosbags message object."""
    name = getattr(msg, '__msgtype__', None)  # rosbags
    if isinstance(name, str):
        return name
    cls = type(msg)  # rclpy: module "pkg.msg._name", class "Name"
    return f'{cls.__module__.split(".")[0]}/msg/{cls.__name__}'


@dataclass(frozen=True)
class MessageHeader:
    """What the time policy and frame builder need to know about the last message."""

    msgtype: str
    stamp_ns: int
    frame_id: str
    width: int
    height: int
    encoding: str  # '' for event arrays and point clouds
    sensor_time_is_ros_time: bool  # events carry ROS stamps already (dvs arrays, point clouds)


@dataclass(frozen=True)
class DecoderStats:
    """Counters of one stream since the decoder was made; skipped events are never returned."""

    messages: int = 0
    events: int = 0
    triggers: int = 0
    out_of_bounds: int = 0
    time_backwards: int = 0
    restarts: int = 0
    unknown_words: int = 0
    invalid_events: int = 0


class EventStreamDecoder:
    """Decode the event messages of one stream to :data:`EVENT_DTYPE` arrays in sensor time.

    ``width``/``height`` give the sensor size where messages do not (point clouds, or
    packets with 0); messages that carry a size are checked against their own.
    ``reorder_tolerance_ns`` keeps events up to that much older than the newest one so far
    (packets that arrive out of order; the event-frame builder sorts them), where the
    default 0 demands non-decreasing time.
    """

    def __init__(
        self, *, width: int = 0, height: int = 0, restart_threshold_ns: int = 1_000_000_000,
        reorder_tolerance_ns: int = 0,
    ) -> None:
        self.width = width
        self.height = height
        self.restart_threshold_ns = restart_threshold_ns
        self.reorder_tolerance_ns = reorder_tolerance_ns
        self.triggers: np.ndarray = empty_triggers()
        self.last_header: MessageHeader | None = None
        self._codecs: dict[str, PacketCodec] = {}
        self._latest_ns: int | None = None
        self._counts = dict.fromkeys(DecoderStats.__dataclass_fields__, 0)

    @property
    def stats(self) -> DecoderStats:
        """A snapshot of the counters, including those the codecs keep."""
        counts = dict(self._counts)
        for codec in self._codecs.values():
            counts['unknown_words'] += getattr(codec, 'unknown_words', 0)
            counts['invalid_events'] += getattr(codec, 'invalid_events', 0)
        return DecoderStats(**counts)

    def reset(self) -> None:
        """Forget the stream state (codec state and newest time); counters are kept."""
        for codec in self._codecs.values():
            codec.reset()
        self._latest_ns = None

    def decode(self, msg: Any) -> np.ndarray:
        """Decode one message object (rclpy or rosbags); returns its change-detection events."""
        msgtype = message_type_name(msg)
        parser = _OBJECT_PARSERS.get(msgtype)
        if parser is None:
            expected = ', '.join(SUPPORTED_MESSAGE_TYPES)
            text = f'event message type {msgtype!r} is not supported; expected one of {expected}'
            raise MessageAdapterError(text)
        return self._decode_content(msgtype, parser(msg))

    def decode_serialized(self, data: Any, msgtype: str, *, serialization: str = 'cdr') -> np.ndarray:
        """Decode raw message bytes: ``serialization`` is ``'cdr'`` (ROS 2) or ``'ros1'``."""
        parser = _RAW_PARSERS.get((msgtype, serialization))
        if parser is None:
            expected = ', '.join(f'{name} ({kind})' for name, kind in sorted(_RAW_PARSERS))
            text = (
                f'serialized event message {msgtype!r} ({serialization}) is not supported; '
                f'expected one of {expected}'
            )
            raise MessageAdapterError(text)
        return self._decode_content(msgtype, parser(data))

    def _decode_content(self, msgtype: str, content: _Content) -> np.ndarray:
        previous = self.last_header
        if previous is not None and content.stamp_ns < previous.stamp_ns - self.restart_threshold_ns:
            self._counts['restarts'] += 1  # header time jumped back: the stream started again
            self.reset()
        width = content.width or self.width
        height = content.height or self.height
        if isinstance(content, EventPacketContent):
            events, triggers = self._decode_packet(content)
            encoding, is_ros_time = content.encoding, content.encoding in _EPOCH_TIME_ENCODINGS
        else:
            events, triggers = content.events, empty_triggers()
            encoding, is_ros_time = '', True
        self.last_header = MessageHeader(
            msgtype, content.stamp_ns, content.frame_id, width, height, encoding, is_ros_time)
        events = self._checked(events, width, height)
        self.triggers = triggers
        self._counts['messages'] += 1
        self._counts['events'] += events.size
        self._counts['triggers'] += triggers.size
        return events

    def _decode_packet(self, content: EventPacketContent) -> tuple[np.ndarray, np.ndarray]:
        factory = PACKET_CODECS.get(content.encoding)
        if factory is None:
            expected = ', '.join(sorted(PACKET_CODECS))
            text = f'EventPacket.encoding {content.encoding!r} is not supported; expected one of {expected}'
            raise MessageAdapterError(text)
        if content.is_bigendian:
            text = f'EventPacket.is_bigendian is set for {content.encoding!r}; only little-endian payloads exist'
            raise MessageAdapterError(text)
        codec = self._codecs.get(content.encoding)
        if codec is None:
            codec = self._codecs[content.encoding] = factory()
        return codec.decode(content.payload, time_base=content.time_base)

    def _checked(self, events: np.ndarray, width: int, height: int) -> np.ndarray:
        """Drop (and count) events outside the sensor or behind the stream's newest time."""
        if events.size == 0:
            return events
        keep = np.ones(events.size, dtype=bool)
        if width > 0 and height > 0:
            keep &= (events['x'] < width) & (events['y'] < height)
            self._counts['out_of_bounds'] += int(events.size - np.count_nonzero(keep))
        times = events['t']
        if self._latest_ns is not None and times[0] < self._latest_ns - self.restart_threshold_ns:
            self._counts['restarts'] += 1
            self._latest_ns = None
        latest = self._latest_ns
        if (latest is None or times[0] >= latest) and not np.any(times[1:] < times[:-1]):
            self._latest_ns = int(times[-1])  # the common case: in order, no running maximum needed
        else:
            newest_before = np.maximum.accumulate(times)
            if latest is not None:
                np.maximum(newest_before, latest, out=newest_before)
            in_order = times >= newest_before - self.reorder_tolerance_ns
            self._counts['time_backwards'] += int(np.count_nonzero(keep & ~in_order))
            keep &= in_order
            self._latest_ns = int(newest_before[-1])
        return events if keep.all() else np.compress(keep, events)
