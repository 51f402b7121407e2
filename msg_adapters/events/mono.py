"""Legacy ``mono`` and ``trigger`` EventPacket payloads (event_array_msgs era) -> numpy.

Both pack one event per little-endian 64-bit word with a 32-bit nanosecond offset
``dt`` from ``time_base`` in bits 0-31 and the polarity / edge in bit 63. ``mono`` adds
x in bits 32-47 and y in bits 48-62; ``trigger`` leaves bits 32-62 unused (its events
come out as trigger records with channel id 0). Sensor time is ``time_base + dt``; a
``time_base`` that makes it leave the int64 range raises (:func:`times_from_base`).
"""

from __future__ import annotations

import numpy as np

from msg_adapters.errors import MessageAdapterError
from msg_adapters.events.dtype import (
    EVENT_DTYPE,
    TRIGGER_DTYPE,
    as_events,
    empty_events,
    empty_triggers,
    times_from_base,
)

__all__ = ['MonoDecoder', 'TriggerDecoder', 'encode_mono']

_DT_MASK = np.uint64(0xFFFFFFFF)


def _words(payload: np.ndarray, encoding: str) -> np.ndarray:
    if payload.size % 8:
        msg = f'{encoding} EventPacket.events has {payload.size} bytes; expected a multiple of 8'
        raise MessageAdapterError(msg)
    return np.ascontiguousarray(payload).view('<u8')


class MonoDecoder:
    """Decoder for ``mono`` packets (stateless: ``time_base`` carries time)."""

    def reset(self) -> None:
        """Nothing to forget."""

    def decode(self, payload: np.ndarray, *, time_base: int, sensor_pixels: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Decode one packet's bytes to (events, no triggers) in sensor ns."""
        words = _words(payload, 'mono')
        events = np.empty(words.size, dtype=EVENT_DTYPE)
        events['t'] = times_from_base(time_base, (words & _DT_MASK).astype(np.int64), encoding='mono')
        events['x'] = (words >> np.uint64(32)) & np.uint64(0xFFFF)
        events['y'] = (words >> np.uint64(48)) & np.uint64(0x7FFF)
        events['p'] = words >> np.uint64(63)
        return events, empty_triggers()


class TriggerDecoder:
    """Decoder for ``trigger`` packets: (no events, trigger records)."""

    def reset(self) -> None:
        """Nothing to forget."""

    def decode(self, payload: np.ndarray, *, time_base: int, sensor_pixels: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Decode one packet's bytes to (no events, triggers) in sensor ns."""
        words = _words(payload, 'trigger')
        triggers = np.zeros(words.size, dtype=TRIGGER_DTYPE)
        triggers['t'] = times_from_base(time_base, (words & _DT_MASK).astype(np.int64), encoding='trigger')
        triggers['edge'] = words >> np.uint64(63)
        return empty_events(), triggers


def encode_mono(events: np.ndarray, *, time_base: int) -> bytes:
    """Encode events as a ``mono`` payload; offsets from ``time_base`` must fit 32 bits (ns)."""
    events = as_events(events)
    dt = events['t'] - time_base
    if events.size and (dt.min() < 0 or dt.max() >= 2**32 or events['y'].max() >= 2**15):
        msg = 'mono encoder needs 0 <= t - time_base < 2^32 ns and y < 32768'
        raise MessageAdapterError(msg)
    words = (
        dt.astype(np.uint64) | (events['x'].astype(np.uint64) << np.uint64(32))
        | (events['y'].astype(np.uint64) << np.uint64(48)) | ((events['p'] != 0).astype(np.uint64) << np.uint64(63))
    )
    return words.astype('<u8').tobytes()
