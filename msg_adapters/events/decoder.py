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
from typing import Any, Protocol

import numpy as np

from msg_adapters.counters import Counters
from msg_adapters.errors import MessageAdapterError
from msg_adapters.events._wire import malformed_input
from msg_adapters.events.dtype import empty_triggers
from msg_adapters.events.evt3 import Evt3Decoder
from msg_adapters.events.formats import EVENT_MESSAGE_FORMATS, EventContent
from msg_adapters.events.libcaer import LibcaerCmpDecoder, LibcaerDecoder
from msg_adapters.events.mono import MonoDecoder, TriggerDecoder
from msg_adapters.events.packet import EventPacketContent
from msg_adapters.registry import lookup
from msg_adapters.stamp import NS_PER_S

__all__ = [
    'DEFAULT_RESTART_THRESHOLD_NS',
    'PACKET_CODECS',
    'SUPPORTED_MESSAGE_TYPES',
    'DecodedMessage',
    'DecoderStats',
    'EventStreamDecoder',
    'MessageHeader',
    'PacketCodec',
    'message_type_name',
]

#: A jump back in time by more than this (a bag played again, a camera restart) restarts a stream.
DEFAULT_RESTART_THRESHOLD_NS = NS_PER_S


class PacketCodec(Protocol):
    """A stateful decoder of one EventPacket encoding.

    ``sensor_pixels`` is width x height of the sensor when known (else 0): codecs whose
    words expand to several events (EVT 3.0 vectors) bound a packet's events by it.
    """

    def decode(self, payload: np.ndarray, *, time_base: int, sensor_pixels: int = 0) -> tuple[np.ndarray, np.ndarray]:
        ...

    def reset(self) -> None: ...


#: EventPacket ``encoding`` -> codec factory.
PACKET_CODECS: dict[str, Callable[[], PacketCodec]] = {
    'evt3': Evt3Decoder,
    'libcaer': LibcaerDecoder,
    'libcaer_cmp': LibcaerCmpDecoder,
    'mono': MonoDecoder,
    'trigger': TriggerDecoder,
}

_MAX_SEQ_GAP = 1_000_000
#: Encodings whose sensor time already counts from the Unix epoch on the host clock.
_EPOCH_TIME_ENCODINGS = frozenset({'libcaer', 'libcaer_cmp'})
_SERIALIZATIONS = ('cdr', 'ros1')

#: Every message type the decoder accepts.
SUPPORTED_MESSAGE_TYPES: tuple[str, ...] = tuple(sorted(EVENT_MESSAGE_FORMATS))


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
class DecodedMessage:
    """One decoded message: its header, its change-detection events (sensor time) and triggers."""

    header: MessageHeader
    events: np.ndarray
    triggers: np.ndarray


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
    invalid_events: int = 0  # malformed events: libcaer valid bit clear, point cloud NaN / out of range
    refused_events: int = 0  # events of packets refused for expanding past what the sensor can emit (evt3)
    lost_packets: int = 0  # EventPacket ``seq`` numbers skipped (dropped on the way: QoS, network)


class EventStreamDecoder:
    """Decode the event messages of one stream to :data:`EVENT_DTYPE` arrays in sensor time.

    ``width``/``height`` is the sensor size (:meth:`set_sensor_size`, or unknown while 0):
    when known, it bounds every event, whatever a message claims; messages that carry a
    size are checked against their own as well. ``restart_threshold_ns``: a jump back of
    ``header.stamp`` or of event time by more than this restarts the stream.
    ``reorder_tolerance_ns`` keeps events up to that much older than the newest one so far
    (packets that arrive out of order; the event-frame builder sorts them), where the
    default 0 demands non-decreasing time.
    """

    def __init__(
        self, *, width: int = 0, height: int = 0, restart_threshold_ns: int = DEFAULT_RESTART_THRESHOLD_NS,
        reorder_tolerance_ns: int = 0,
    ) -> None:
        self.width = width
        self.height = height
        self.restart_threshold_ns = restart_threshold_ns
        self.reorder_tolerance_ns = reorder_tolerance_ns
        self._last_stamp_ns: int | None = None
        self._last_seq: int | None = None
        self._codecs: dict[str, PacketCodec] = {}
        self._latest_ns: int | None = None
        self._counts = Counters(DecoderStats)

    @property
    def stats(self) -> DecoderStats:
        """A snapshot of the counters, including those the codecs keep."""
        return self._counts.snapshot(
            unknown_words=self._counts['unknown_words'] + sum(
                getattr(codec, 'unknown_words', 0) for codec in self._codecs.values()),
            invalid_events=self._counts['invalid_events'] + sum(
                getattr(codec, 'invalid_events', 0) for codec in self._codecs.values()),
            refused_events=sum(getattr(codec, 'refused_events', 0) for codec in self._codecs.values()))

    def set_sensor_size(self, width: int, height: int) -> None:
        """Bound every later event by a ``width`` x ``height`` sensor."""
        self.width, self.height = width, height

    def reset(self) -> None:
        """Forget the stream state (codec state and newest time); counters are kept."""
        for codec in self._codecs.values():
            codec.reset()
        self._latest_ns = None

    def decode(self, msg: Any) -> DecodedMessage:
        """Decode one message object (rclpy or rosbags).

        Every problem with the message raises :class:`MessageAdapterError`.
        """
        msgtype = message_type_name(msg)
        entry = lookup(EVENT_MESSAGE_FORMATS, msgtype, what='event message type', error=MessageAdapterError)
        with malformed_input(msgtype):
            return self._decode_content(msgtype, entry.from_object(msg))

    def decode_serialized(self, data: Any, msgtype: str, *, serialization: str = 'cdr') -> DecodedMessage:
        """Decode raw message bytes: ``serialization`` is ``'cdr'`` (ROS 2) or ``'ros1'``.

        Every problem with the bytes raises :class:`MessageAdapterError`.
        """
        entry = lookup(EVENT_MESSAGE_FORMATS, msgtype, what='serialized event message type',
                       error=MessageAdapterError)
        lookup(_SERIALIZATIONS, serialization, what='serialization', error=MessageAdapterError)
        with malformed_input(f'{msgtype} ({serialization})'):
            return self._decode_content(msgtype, entry.parser(serialization)(data))

    def _decode_content(self, msgtype: str, content: EventContent) -> DecodedMessage:
        if self._last_stamp_ns is not None and content.stamp_ns < self._last_stamp_ns - self.restart_threshold_ns:
            self._counts.add('restarts')  # header time jumped back: the stream started again
            self.reset()
        self._last_stamp_ns = content.stamp_ns
        if isinstance(content, EventPacketContent):
            self._count_lost(content.seq)
            events, triggers = self._decode_packet(content)
            encoding, is_ros_time = content.encoding, content.encoding in _EPOCH_TIME_ENCODINGS
        else:
            events, triggers = content.events, empty_triggers()
            encoding, is_ros_time = '', True
            self._counts.add('invalid_events', content.invalid_events)
        width, height = content.width or self.width, content.height or self.height
        header = MessageHeader(msgtype, content.stamp_ns, content.frame_id, width, height, encoding, is_ros_time)
        events = self._checked(events, content.width, content.height)
        self._counts.add('messages')
        self._counts.add('events', events.size)
        self._counts.add('triggers', triggers.size)
        return DecodedMessage(header, events, triggers)

    def _count_lost(self, seq: int) -> None:
        # Drivers number packets 1, 2, 3...; a gap is packets lost on the way. A step back (or a
        # jump past _MAX_SEQ_GAP) is a restarted driver, not a loss; drivers that leave seq 0 count nothing.
        last, self._last_seq = self._last_seq, seq
        if last is not None and 0 < seq - last - 1 <= _MAX_SEQ_GAP:
            self._counts.add('lost_packets', seq - last - 1)

    def _decode_packet(self, content: EventPacketContent) -> tuple[np.ndarray, np.ndarray]:
        factory = lookup(PACKET_CODECS, content.encoding, what='EventPacket.encoding', error=MessageAdapterError)
        if content.is_bigendian:
            text = f'EventPacket.is_bigendian is set for {content.encoding!r}; only little-endian payloads exist'
            raise MessageAdapterError(text)
        codec = self._codecs.get(content.encoding)
        if codec is None:
            codec = self._codecs[content.encoding] = factory()
        # The smallest size known bounds the pixels: events outside either are dropped anyway.
        sizes = [w * h for w, h in ((self.width, self.height), (content.width, content.height)) if w > 0 and h > 0]
        return codec.decode(content.payload, time_base=content.time_base, sensor_pixels=min(sizes, default=0))

    def _checked(self, events: np.ndarray, message_width: int, message_height: int) -> np.ndarray:
        """Drop (and count) events outside the sensor or the message's size, or behind the newest time."""
        if events.size == 0:
            return events
        keep = np.ones(events.size, dtype=bool)
        for width, height in ((self.width, self.height), (message_width, message_height)):
            if width > 0 and height > 0:
                keep &= (events['x'] < width) & (events['y'] < height)
        self._counts.add('out_of_bounds', int(events.size - np.count_nonzero(keep)))
        times = events['t']
        if self._latest_ns is not None and times[0] < self._latest_ns - self.restart_threshold_ns:
            self._counts.add('restarts')
            self._latest_ns = None
        latest = self._latest_ns
        if (latest is None or times[0] >= latest) and not np.any(times[1:] < times[:-1]):
            self._latest_ns = int(times[-1])  # the common case: in order, no running maximum needed
        else:
            newest_before = np.maximum.accumulate(times)
            if latest is not None:
                np.maximum(newest_before, latest, out=newest_before)
            in_order = times >= newest_before - self.reorder_tolerance_ns
            self._counts.add('time_backwards', int(np.count_nonzero(keep & ~in_order)))
            keep &= in_order
            self._latest_ns = int(newest_before[-1])
        return events if keep.all() else np.compress(keep, events)
