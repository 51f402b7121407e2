"""Small DDD20 recordings written in the dataset's raw HDF5 layout, for tests.

The layout is the one ddd20-utils' recorder writes (``record.py``, ``datasets.py``,
``interfaces/caer.py``), written here from that description with ``struct`` and h5py,
independently of the reader (:mod:`fe_fusion_vpr_ros.bag.ddd20`), so a test checks the
reader against what was written:

- ``dvs/data`` (N x 3 variable-length uint8): host receive time in microseconds as ASCII
  digits, the 28-byte libcaer packet header, the packet's events; ``dvs/timestamp``
  the host time as an integer;
- vehicle signals (``latitude``, ``longitude``, ``vehicle_speed``): ``data`` (N x 2
  float: host microseconds, value) and ``timestamp``;
- every dataset grown in blocks of :data:`GROWTH_ROWS` rows, the unused ones left zero.

The drive: a camera of ``width`` x ``height`` pixels, ``frames`` APS frames ``frame_period_us``
apart, before each frame ``packets_per_frame`` polarity packets of ``events_per_packet``
events, one special-event packet at the start, and GPS at 10 Hz going north at
``speed_mps`` from :data:`ORIGIN`. Each DAVIS packet's host time is its first device time
plus :data:`HOST_OFFSET_US` (the reader's clock offset is then exact).
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

__all__ = ['GROWTH_ROWS', 'HOST_OFFSET_US', 'ORIGIN', 'WrittenDdd20', 'write_ddd20_recording']

GROWTH_ROWS = 128
#: Host clock minus device clock of the written recordings (host time about 2017-08-06, as rec1501983083).
HOST_OFFSET_US = 1_501_983_083_000_000 - 5_000_000
DEVICE_START_US = 5_000_000
#: (latitude, longitude) of the first GPS fix.
ORIGIN = (47.3769, 8.5417)
_METRES_PER_DEGREE_LATITUDE = 111_132.0  # close enough for a test route of metres


@dataclass(frozen=True)
class WrittenDdd20:
    """What :func:`write_ddd20_recording` wrote (the expected values of a test)."""

    path: Path
    width: int
    height: int
    frame_stamps_ns: tuple[int, ...]  # host-clock end-of-frame stamps of the readable frames
    event_packets: int  # readable polarity packets
    events: int  # readable events
    on_events: int
    fixes: tuple[tuple[int, float, float], ...]  # (host ns, latitude, longitude) of the readable part
    damaged_row: int | None  # the dvs/data row cut short, if any


def _header(kind: int, size: int, number: int, overflow: int = 0) -> bytes:
    # libcaer EventPacketHeader: type, source, event size, ts offset, ts overflow, capacity, number, valid
    return struct.pack('<hhiiiiii', kind, 1, size, 4, overflow, number, number, number)


def _grown(rows: int) -> int:
    return max(GROWTH_ROWS, -(-rows // GROWTH_ROWS) * GROWTH_ROWS)


def write_ddd20_recording(path: str | os.PathLike[str], *, frames: int = 12, width: int = 64, height: int = 48,
                          frame_period_us: int = 50_000, packets_per_frame: int = 2, events_per_packet: int = 300,
                          speed_mps: float = 10.0, seed: int = 0, cut_packet: int | None = None) -> WrittenDdd20:
    """Write a DDD20 recording to ``path``; ``cut_packet`` cuts that DAVIS packet short (damage).

    With ``cut_packet`` the rows after the cut one are written whole (the recorder went on),
    but a reader must stop at the damage: the returned counts are those before it.
    """
    rng = np.random.default_rng(seed)
    rows: list[tuple[bytes, bytes, bytes]] = []
    hosts: list[int] = []
    frame_stamps, packets, events, on_events = [], 0, 0, 0
    damaged_row = None

    def add(host_us: int, header: bytes, body: bytes) -> None:
        nonlocal damaged_row
        if cut_packet is not None and len(rows) == cut_packet:
            body = body[:len(body) // 2]
            damaged_row = len(rows)
        rows.append((str(host_us).encode(), header, body))
        hosts.append(host_us)

    # A special event packet first (a timestamp reset marker): read past, not replayed.
    add(DEVICE_START_US + HOST_OFFSET_US, _header(0, 8, 1), struct.pack('<Ii', 1, DEVICE_START_US))
    for frame in range(frames):
        end_us = DEVICE_START_US + (frame + 1) * frame_period_us
        span = frame_period_us // packets_per_frame
        for packet in range(packets_per_frame):
            first_us = end_us - frame_period_us + packet * span
            ts = np.sort(rng.integers(first_us, first_us + span, events_per_packet)).astype(np.int32)
            ts[0] = first_us
            x = rng.integers(0, width, events_per_packet).astype(np.uint32)
            y = rng.integers(0, height, events_per_packet).astype(np.uint32)
            polarity = rng.integers(0, 2, events_per_packet).astype(np.uint32)
            records = np.empty(events_per_packet, dtype=[('data', '<u4'), ('ts', '<i4')])
            records['data'] = (x << 17) | (y << 2) | (polarity << 1) | 1
            records['ts'] = ts
            add(first_us + HOST_OFFSET_US, _header(1, 8, events_per_packet), records.tobytes())
            if damaged_row is None:
                packets += 1
                events += events_per_packet
                on_events += int(polarity.sum())
        pixels = rng.integers(0, 65536, (height, width)).astype('<u2')
        start_exposure = end_us - frame_period_us // 2
        frame_header = struct.pack('<9i', 0, end_us - frame_period_us, end_us, start_exposure, end_us - 100,
                                   width, height, 0, 0)
        body = frame_header + pixels.tobytes()
        add(end_us + HOST_OFFSET_US, _header(2, len(body), 1), body)
        if damaged_row is None:
            frame_stamps.append((end_us + HOST_OFFSET_US) * 1000)
    last_host = hosts[-1] if damaged_row is None else hosts[damaged_row - 1]
    fix_hosts = np.arange(hosts[0], hosts[-1] + 1, 100_000, dtype=np.int64)
    north_m = speed_mps * (fix_hosts - fix_hosts[0]) / 1e6
    latitude = ORIGIN[0] + north_m / _METRES_PER_DEGREE_LATITUDE
    longitude = np.full(fix_hosts.size, ORIGIN[1])
    fixes = tuple((int(t) * 1000, float(a), float(o)) for t, a, o in zip(fix_hosts, latitude, longitude, strict=True)
                  if t <= last_host)
    path = Path(path)
    with h5py.File(path, 'w') as file:
        cells = h5py.vlen_dtype(np.uint8)
        data = file.create_dataset('dvs/data', (_grown(len(rows)), 3), maxshape=(None, 3),
                                   chunks=(GROWTH_ROWS, 3), dtype=cells)
        for index, row in enumerate(rows):
            data[index] = [np.frombuffer(cell, dtype=np.uint8) for cell in row]
        stamps = np.zeros(_grown(len(rows)), dtype=np.int64)
        stamps[:len(hosts)] = hosts
        file.create_dataset('dvs/timestamp', data=stamps, maxshape=(None,), chunks=(GROWTH_ROWS,))
        speed = np.full(fix_hosts.size, speed_mps * 3.6)  # OpenXC reports km/h
        for name, values in (('latitude', latitude), ('longitude', longitude), ('vehicle_speed', speed)):
            table = np.zeros((_grown(fix_hosts.size), 2))
            table[:fix_hosts.size, 0], table[:fix_hosts.size, 1] = fix_hosts, values
            file.create_dataset(f'{name}/data', data=table, maxshape=(None, 2), chunks=(GROWTH_ROWS, 2))
            file.create_dataset(f'{name}/timestamp', data=table[:, 0].astype(np.int64), maxshape=(None,),
                                chunks=(GROWTH_ROWS,))
    return WrittenDdd20(path, width, height, tuple(frame_stamps), packets, events, on_events, fixes, damaged_row)
