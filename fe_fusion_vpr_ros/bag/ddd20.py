"""DDD20 recordings (``recNNNNNNNNNN.hdf5``) read as a bag: DAVIS frames, polarity events, GPS fixes.

DDD20 (the DAVIS Driving Dataset 2020) stores each drive in one HDF5 file, written by the
dataset's own recorder (ddd20-utils ``record.py`` / ``datasets.py``):

- ``dvs/data``: one row per libcaer packet, three variable-length uint8 cells: the host
  receive time in microseconds as ASCII decimal digits, the 28-byte libcaer packet header
  (``<hhiiiiii``: type, source, event size, timestamp offset, timestamp overflow,
  capacity, number, valid) and the packet's events. ``dvs/timestamp`` repeats the host time.
  Type 1 packets hold polarity events (8 bytes each: a uint32 with bit 0 valid, bit 1
  polarity, bits 2-16 y, bits 17-31 x, and an int32 device-time microsecond counter),
  type 2 packets hold APS frames (a 36-byte header of nine int32: info, frame start/end,
  exposure start/end, width, height, x, y position; then 16-bit pixels).
- One group per OpenXC vehicle signal (``latitude``, ``longitude``, ``vehicle_speed``,
  ``steering_wheel_angle``, ...): ``data`` rows of (host time in microseconds, value).

The recorder grows every dataset in blocks, so a recording ends at the first row whose host
time is empty (or zero); those rows are not data.

:class:`Ddd20Reader` offers the interface of rosbags' per-file readers (``connections``
and ``messages``), so :class:`~fe_fusion_vpr_ros.bag.BagReader` opens a DDD20 file as it
opens a bag, and every tool replays it through the one ingestion path: frames become
``sensor_msgs/Image`` (``mono16``) on :data:`IMAGE_TOPIC`, polarity packets become
``event_camera_msgs/EventPacket`` (encoding ``libcaer``: the packet's own bytes) on
:data:`EVENT_TOPIC`, and latitude / longitude become ``sensor_msgs/NavSatFix`` on
:data:`FIX_TOPIC` (each latitude sample with the longitude sample nearest in time, within
:data:`FIX_PAIRING_US`). Messages come in host-time order; that is their log time.

Frames and events carry the camera's device clock; GPS carries the host clock. Device time
is put on the host clock by one offset, taken from the first DAVIS packet (its host receive
time minus its first device time) and taken again after a device timestamp reset (device
time jumping back by more than :data:`RESET_JUMP_US`). A frame's stamp is its end-of-frame
time, as the dataset's ``export.py`` uses it.

A recording damaged part-way (a packet shorter than its header says, a header that is not
28 bytes, an unreadable block) is read up to the damage: :meth:`Ddd20Reader.messages` then
raises :class:`BagError` saying where, which the replay keeps as where the recording
stopped. An HDF5 file without DDD20's ``dvs`` layout is refused at open, naming what was
expected. An HDF5 file cut short (a partial download) cannot be opened at all: HDF5 keeps
its index at the end.
"""

from __future__ import annotations

import heapq
import os
import struct
from collections.abc import Collection, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from rosbags.interfaces import Connection, ConnectionExtRosbag2, MessageDefinition, MessageDefinitionFormat

from fe_fusion_vpr_ros.bag.errors import BagError
from msg_adapters import image_fields
from msg_adapters.events.packet import encode_event_packet_cdr

__all__ = [
    'DDD20_SUFFIXES',
    'EVENT_TOPIC',
    'FIX_PAIRING_US',
    'FIX_TOPIC',
    'IMAGE_TOPIC',
    'RESET_JUMP_US',
    'Ddd20Reader',
    'Ddd20Scan',
]

#: File suffixes read as DDD20 recordings.
DDD20_SUFFIXES: tuple[str, ...] = ('.hdf5', '.h5')
IMAGE_TOPIC = '/dvs/image_raw'
EVENT_TOPIC = '/dvs/events'
FIX_TOPIC = '/gps/fix'
#: A latitude sample is paired with the nearest longitude sample within this many microseconds.
FIX_PAIRING_US = 1_000_000
#: Device time jumping back by more than this is a timestamp reset: the clock offset is taken again.
RESET_JUMP_US = 1_000_000

_HEADER = struct.Struct('<hhiiiiii')  # libcaer EventPacketHeader, 28 bytes
_FRAME_HEADER = struct.Struct('<9i')  # libcaer FrameEvent fields before the pixels, 36 bytes
_POLARITY, _FRAME = 1, 2  # libcaer event types
_POLARITY_SIZE = 8
_OVERFLOW_US = 1 << 31  # libcaer timestamps are 31 bits; the header's overflow counts their wraps
_BLOCK = 1024  # rows read at once
_TYPES = {IMAGE_TOPIC: 'sensor_msgs/msg/Image', EVENT_TOPIC: 'event_camera_msgs/msg/EventPacket',
          FIX_TOPIC: 'sensor_msgs/msg/NavSatFix'}
_FRAME_ID = 'davis'


@dataclass(frozen=True)
class Ddd20Scan:
    """What the scan at open found: the packets to replay (one entry each) and where the recording ends."""

    rows: np.ndarray  # dvs/data rows of polarity and frame packets, in order
    kinds: np.ndarray  # their libcaer event types
    sizes: np.ndarray  # their bytes per event
    overflows: np.ndarray  # their timestamp overflow counts (wraps of the 31-bit counter)
    numbers: np.ndarray  # their event counts (frames for a frame packet)
    host_us: np.ndarray  # their host receive times
    other_packets: int  # packets of other types (special, IMU), not replayed
    damage: str | None  # None: the recording ends cleanly (at its first unused row or its last row)


def _host_time(cell: np.ndarray) -> int | None:
    """The host time of a ``dvs/data`` row, None for an empty (unused) row."""
    text = cell.tobytes()
    if not text:
        return None
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f'host time {text[:20]!r} is not decimal digits') from None
    return value or None


class Ddd20Reader:
    """One DDD20 recording with the interface of a rosbags per-file reader (see the module docstring).

    ``typestore`` serializes the frames and fixes (the :class:`BagReader`'s own, ROS 2).
    """

    def __init__(self, path: str | os.PathLike[str], *, typestore: Any) -> None:
        self.path = Path(path)
        self.typestore = typestore
        self._file: h5py.File | None = None
        self.scan: Ddd20Scan | None = None
        self._damage: str | None = None  # where the last messages() found the recording damaged
        self._end_ns: int | None = None  # and the log time of its last readable DAVIS packet
        self._fixes: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._signals: tuple[str, ...] = ()  # the vehicle signals, listed once at open
        self.connections: list[Connection] = []

    # -- opening -------------------------------------------------------------------------------

    def open(self) -> None:
        """Open the file, check its layout and scan its packet headers (raises :class:`BagError`)."""
        try:
            self._file = h5py.File(self.path, 'r')
        except OSError as err:
            why = ('the file is cut short (HDF5 keeps its index at the end, so no part of it can be read; '
                   'copy or download it again)' if 'truncated' in str(err) else 'not a readable HDF5 file')
            msg = f'DDD20 recording {self.path}: {why} ({err})'
            raise BagError(msg) from err
        try:
            self._check_layout()
            self._signals = tuple(sorted(name for name, item in self._file.items()
                                         if name != 'dvs' and _is_signal(item)))
            self.scan = self._scan()
            self._fixes = self._paired_fixes()
        except BaseException:
            self.close()
            raise
        counts = {IMAGE_TOPIC: int(self.scan.numbers[self.scan.kinds == _FRAME].sum()),
                  EVENT_TOPIC: int(np.count_nonzero(self.scan.kinds == _POLARITY))}
        if self._fixes[0].size:
            counts[FIX_TOPIC] = int(self._fixes[0].size)
        self.connections = [
            Connection(index, topic, _TYPES[topic], MessageDefinition(MessageDefinitionFormat.NONE, ''), '', count,
                       ConnectionExtRosbag2('cdr', []), self)
            for index, (topic, count) in enumerate(counts.items(), start=1)]

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> Ddd20Reader:
        self.open()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _check_layout(self) -> None:
        file = self._file
        dvs = file.get('dvs')
        data = dvs.get('data') if isinstance(dvs, h5py.Group) else None
        timestamps = dvs.get('timestamp') if isinstance(dvs, h5py.Group) else None
        shaped = (isinstance(data, h5py.Dataset) and data.ndim == 2 and data.shape[1] == 3
                  and h5py.check_vlen_dtype(data.dtype) == np.dtype(np.uint8) and isinstance(timestamps, h5py.Dataset))
        if not shaped:
            found = ', '.join(f'{name} ({_describe(item)})' for name, item in sorted(file.items())) or 'nothing'
            msg = (f'{self.path} is not a DDD20 recording: expected a "dvs" group with "data" (rows of 3 '
                   'variable-length uint8 cells: host time, libcaer packet header, packet) and "timestamp"; '
                   f'found {found}')
            raise BagError(msg)

    def _scan(self) -> Ddd20Scan:
        """Every packet header, up to the first unused row or the first damaged one."""
        data = self._file['dvs']['data']
        # One int64 array per block (not a tuple per row): an hour of DAVIS is millions of packets.
        blocks: list[np.ndarray] = []
        other, damage = 0, None
        for start in range(0, data.shape[0], _BLOCK):
            try:
                block = data[start:start + _BLOCK, 0:2]
            except (OSError, ValueError, RuntimeError) as err:  # h5py raises these on unreadable chunks
                damage = f'dvs/data rows {start}..{start + _BLOCK - 1} are unreadable ({err})'
                break
            fields: list[tuple[int, ...]] = []  # row, kind, size, overflow, number, host time
            ended, damage, other = _scan_block(block, start, fields, other)
            blocks.append(np.asarray(fields, dtype=np.int64).reshape(-1, 6))
            if ended or damage:
                break
        columns = np.concatenate(blocks or [np.zeros((0, 6), dtype=np.int64)]).T
        return Ddd20Scan(*columns[:5], host_us=columns[5], other_packets=other, damage=damage)

    # -- vehicle signals -----------------------------------------------------------------------

    @property
    def signals(self) -> tuple[str, ...]:
        """The vehicle signals the recording holds (groups with a (time, value) ``data`` table)."""
        self._require_open()
        return self._signals

    def signal(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(host stamps in ns, float64 values) of one vehicle signal, its unused rows dropped."""
        if name not in self.signals:
            msg = f'DDD20 recording {self.path}: no vehicle signal {name!r}; it has {", ".join(self.signals) or "none"}'
            raise BagError(msg)
        table = np.asarray(self._file[name]['data'][...], dtype=np.float64)
        used = table[:, 0] > 0
        return np.round(table[used, 0]).astype(np.int64) * 1000, table[used, 1]

    def _paired_fixes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(host µs, latitude, longitude) of every latitude sample with a longitude sample near it."""
        if not {'latitude', 'longitude'} <= set(self.signals):
            return np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0)
        lat_ns, latitude = self.signal('latitude')
        lon_ns, longitude = self.signal('longitude')
        if not lon_ns.size:
            return np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0)
        order = np.argsort(lon_ns, kind='stable')
        lon_ns, longitude = lon_ns[order], longitude[order]
        after = np.clip(np.searchsorted(lon_ns, lat_ns), 1, lon_ns.size - 1) if lon_ns.size > 1 else np.zeros_like(
            lat_ns)
        before = np.maximum(after - 1, 0)
        nearest = np.where(np.abs(lon_ns[before] - lat_ns) <= np.abs(lon_ns[after] - lat_ns), before, after)
        paired = np.abs(lon_ns[nearest] - lat_ns) <= FIX_PAIRING_US * 1000
        return lat_ns[paired] // 1000, latitude[paired], longitude[nearest[paired]]

    # -- messages ------------------------------------------------------------------------------

    def _require_open(self) -> None:
        if self._file is None or self.scan is None:
            msg = f'DDD20 recording {self.path} is not open; use it as a context manager'
            raise BagError(msg)

    def messages(self, connections: Collection[Connection] = (), start: int | None = None,
                 stop: int | None = None) -> Iterator[tuple[Connection, int, bytes]]:
        """(connection, host log time in ns, CDR bytes) of the chosen topics, in host-time order.

        Raises :class:`BagError` after the last readable message of a damaged recording.
        """
        self._require_open()
        wanted = {connection.topic: connection for connection in (connections or self.connections)}
        streams = []
        if IMAGE_TOPIC in wanted or EVENT_TOPIC in wanted:
            streams.append(self._davis_messages(wanted))
        if FIX_TOPIC in wanted:
            streams.append(self._fix_messages(wanted[FIX_TOPIC]))
        scan = self.scan
        self._damage = scan.damage
        # A damaged recording ends at its last readable DAVIS packet, for the GPS fixes too.
        self._end_ns = (int(scan.host_us[-1]) * 1000 if scan.host_us.size else -1) if scan.damage else None
        for connection, stamp_ns, data in heapq.merge(*streams, key=lambda item: item[1]):
            if self._end_ns is not None and stamp_ns > self._end_ns:
                break
            if (start is None or stamp_ns >= start) and (stop is None or stamp_ns < stop):
                yield connection, stamp_ns, data
        if self._damage:
            msg = f'DDD20 recording {self.path}: {self._damage}; read up to there'
            raise BagError(msg)

    def _fix_messages(self, connection: Connection) -> Iterator[tuple[Connection, int, bytes]]:
        types = self.typestore.types
        status = types['sensor_msgs/msg/NavSatStatus'](status=0, service=1)  # STATUS_FIX, SERVICE_GPS
        for host_us, latitude, longitude in zip(*self._fixes, strict=True):
            stamp = int(host_us) * 1000
            fix = types['sensor_msgs/msg/NavSatFix'](
                header=self._header(stamp, 'gps'), status=status, latitude=float(latitude),
                longitude=float(longitude), altitude=float('nan'), position_covariance=np.zeros(9),
                position_covariance_type=0)  # COVARIANCE_TYPE_UNKNOWN: OpenXC reports none
            yield connection, stamp, bytes(self.typestore.serialize_cdr(fix, connection.msgtype))

    def _header(self, stamp_ns: int, frame_id: str) -> Any:
        types = self.typestore.types
        stamp = types['builtin_interfaces/msg/Time'](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
        return types['std_msgs/msg/Header'](stamp=stamp, frame_id=frame_id)

    def _davis_messages(self, wanted: dict[str, Connection]) -> Iterator[tuple[Connection, int, bytes]]:
        """Frames and polarity packets in row order, until the end or the first damaged body."""
        data, scan = self._file['dvs']['data'], self.scan
        clock = _DeviceClock()
        size = (0, 0)  # (width, height) of the last frame: the event packets' sensor size
        sequence, last_ns = 0, -1
        for first in range(0, scan.rows.size, _BLOCK):
            rows = scan.rows[first:first + _BLOCK]
            try:
                bodies = data[int(rows[0]):int(rows[-1]) + 1, 2]
            except (OSError, ValueError, RuntimeError) as err:
                self._damage, self._end_ns = f'dvs/data rows {rows[0]}..{rows[-1]}: packets unreadable ({err})', last_ns
                return
            for index in range(first, first + rows.size):
                row, kind, event_size, overflow, number, host_us = (
                    int(column[index]) for column in (scan.rows, scan.kinds, scan.sizes, scan.overflows,
                                                      scan.numbers, scan.host_us))
                body = bodies[row - int(rows[0])]
                if event_size <= 0 or body.size < number * event_size:
                    self._damage = (f'dvs/data row {row}: packet of {body.size} bytes, its header says {number} '
                                    f'events of {event_size} bytes')
                    self._end_ns = last_ns
                    return
                overflow_us, log_ns = overflow * _OVERFLOW_US, host_us * 1000
                last_ns = log_ns  # this packet is whole: the readable recording reaches it
                if kind == _FRAME:
                    for frame in _frames(body, number, event_size):
                        if frame is None:
                            self._damage = f'dvs/data row {row}: a frame whose size does not fit its packet'
                            self._end_ns = last_ns
                            return
                        clock.anchor(host_us, overflow_us + frame.end_us)
                        size = (frame.width, frame.height)
                        if IMAGE_TOPIC in wanted:
                            image = self.typestore.types['sensor_msgs/msg/Image'](
                                header=self._header(clock.to_host_ns(overflow_us + frame.end_us), _FRAME_ID),
                                **image_fields(frame.pixels, 'mono16'))
                            yield (wanted[IMAGE_TOPIC], log_ns,
                                   bytes(self.typestore.serialize_cdr(image, 'sensor_msgs/msg/Image')))
                    continue
                if event_size != _POLARITY_SIZE:
                    self._damage = f'dvs/data row {row}: polarity events of {event_size} bytes, expected 8'
                    self._end_ns = last_ns
                    return
                payload = body[:number * _POLARITY_SIZE]
                if number:
                    clock.anchor(host_us, overflow_us + int(payload[4:8].view('<i4')[0]))
                if EVENT_TOPIC in wanted and clock.offset_us is not None:
                    sequence += 1
                    yield wanted[EVENT_TOPIC], log_ns, encode_event_packet_cdr(
                        payload, encoding='libcaer', stamp_ns=log_ns, frame_id=_FRAME_ID, width=size[0],
                        height=size[1], seq=sequence, time_base=(clock.offset_us + overflow_us) * 1000)


def _scan_block(block: np.ndarray, start: int, fields: list[tuple[int, ...]], other: int,
                ) -> tuple[bool, str | None, int]:
    """Append the block's replayable packet headers to ``fields``: (ended, damage, other packets)."""
    for offset, (stamp_cell, header_cell) in enumerate(block):
        row = start + offset
        try:
            host = _host_time(stamp_cell)
        except ValueError as err:
            return False, f'dvs/data row {row}: {err}', other
        if host is None:
            return True, None, other
        if header_cell.size != _HEADER.size:
            return False, f'dvs/data row {row}: header of {header_cell.size} bytes, expected {_HEADER.size}', other
        kind, _, size, _, overflow, _, number, _ = _HEADER.unpack(header_cell.tobytes())
        if kind in (_POLARITY, _FRAME):
            fields.append((row, kind, size, overflow, number, host))
        else:
            other += 1
    return False, None, other


def _describe(item: Any) -> str:
    if isinstance(item, h5py.Group):
        return 'group of ' + (', '.join(sorted(item)) or 'nothing')
    return f'dataset {item.shape} {item.dtype}'


def _is_signal(item: Any) -> bool:
    data = item.get('data') if isinstance(item, h5py.Group) else None
    return isinstance(data, h5py.Dataset) and data.ndim == 2 and data.shape[1] == 2


class _DeviceClock:
    """Device microseconds -> host nanoseconds by one offset, taken again after a timestamp reset."""

    def __init__(self) -> None:
        self.offset_us: int | None = None
        self._last_device_us: int | None = None

    def anchor(self, host_us: int, device_us: int) -> None:
        """Take the offset from the first packet, and again when device time jumps back (a reset)."""
        if self.offset_us is None or (self._last_device_us is not None
                                      and device_us < self._last_device_us - RESET_JUMP_US):
            self.offset_us = host_us - device_us
        self._last_device_us = device_us

    def to_host_ns(self, device_us: int) -> int:
        return (device_us + (self.offset_us or 0)) * 1000


@dataclass(frozen=True)
class _Frame:
    end_us: int
    width: int
    height: int
    pixels: np.ndarray  # (height, width) uint16


def _frames(body: np.ndarray, number: int, event_size: int) -> Iterator[_Frame | None]:
    """The frames of one frame packet; None for one whose size does not fit (damage)."""
    for index in range(number):
        event = body[index * event_size:(index + 1) * event_size]
        if event.size < _FRAME_HEADER.size:
            yield None
            return
        _, _, end_us, _, _, width, height, _, _ = _FRAME_HEADER.unpack(event[:_FRAME_HEADER.size].tobytes())
        pixels = event[_FRAME_HEADER.size:_FRAME_HEADER.size + 2 * max(width, 0) * max(height, 0)]
        if width <= 0 or height <= 0 or pixels.size != 2 * width * height:
            yield None
            return
        yield _Frame(end_us, width, height, pixels.view('<u2').reshape(height, width))
