"""iniVation ``libcaer`` and ``libcaer_cmp`` EventPacket payloads -> numpy events.

``libcaer`` (as written by the ROS libcaer driver) packs each polarity event in 8 bytes:
a little-endian uint32 ``data`` (bit 0 valid, bit 1 polarity, bits 2-16 y, bits 17-31 x)
and an int32 microsecond timestamp that is 31 bits wide. The driver puts the host time
at start-up plus the high timestamp bits into ``time_base``, so sensor time in ns is
``time_base + 1000 * ts``, plus ``2^31 * 1000`` for every wrap of ``ts`` inside the packet
(a drop of ``ts``). The driver writes the valid bit as set; events with it cleared are
counted in ``invalid_events`` and skipped. In both encodings a ``time_base`` (a uint64)
that puts event times outside int64 nanoseconds raises :class:`MessageAdapterError`.

``libcaer_cmp`` is the driver's compressed form: 16-bit words, top 4 bits the type:
TIME_HIGH (0) and TIME_LOW (1) give microseconds since ``time_base`` (reset in each
packet), ADDR_X (2) sets the column, ADDR_Y (3) emits one event at (column, y) with its
polarity bit, VECT_BASE_Y (4) sets a base row and polarity and VECT_8 (5) emits up to 8
events in rows base .. base + 7, then advances the base by 8. The column and vector base
carry over between packets. Other word types (the reference decoder ignores VECT_12 as
unused) are counted in ``unknown_words`` and skipped.
"""

from __future__ import annotations

import numpy as np

from msg_adapters.errors import MessageAdapterError
from msg_adapters.events._words import StateWords, as_words, expand_valid_bits, state_table
from msg_adapters.events.dtype import EVENT_DTYPE, MAX_TIME_NS, as_events, empty_triggers, times_from_base

__all__ = ['LIBCAER_ROLLOVER_NS', 'LibcaerCmpDecoder', 'LibcaerDecoder', 'encode_libcaer']

#: Time added for each wrap of the 31-bit microsecond counter.
LIBCAER_ROLLOVER_NS = (1 << 31) * 1000
_NS_PER_US = 1000
# More wraps than this in one packet would overflow int64 nanoseconds (ts * 1000 < one rollover).
_MAX_WRAPS = (MAX_TIME_NS - LIBCAER_ROLLOVER_NS) // LIBCAER_ROLLOVER_NS
_LIBCAER_RECORD = np.dtype([('data', '<u4'), ('ts', '<i4')])


class LibcaerDecoder:
    """Decoder for ``libcaer`` packets (stateless across packets: ``time_base`` carries time)."""

    def __init__(self) -> None:
        self.invalid_events = 0

    def reset(self) -> None:
        """Nothing to forget: each packet carries its own time base."""

    def decode(self, payload: np.ndarray, *, time_base: int, sensor_pixels: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Decode one packet's bytes to (events, no triggers) in sensor ns."""
        if payload.size % _LIBCAER_RECORD.itemsize:
            msg = f'libcaer EventPacket.events has {payload.size} bytes; expected a multiple of 8'
            raise MessageAdapterError(msg)
        records = np.ascontiguousarray(payload).view(_LIBCAER_RECORD)
        data = records['data']
        ts = records['ts'].astype(np.int64)
        wraps = np.cumsum(np.diff(ts, prepend=ts[:1]) < 0) if ts.size else ts
        if ts.size and int(wraps[-1]) > _MAX_WRAPS:  # checked before numpy multiplies and wraps around
            msg = f'libcaer EventPacket.events: {int(wraps[-1])} timestamp wraps in one packet overflow int64 ns'
            raise MessageAdapterError(msg)
        valid = (data & 1).astype(bool)
        self.invalid_events += int(valid.size - np.count_nonzero(valid))
        events = np.empty(int(np.count_nonzero(valid)), dtype=EVENT_DTYPE)
        offsets = np.compress(valid, wraps * LIBCAER_ROLLOVER_NS + ts * _NS_PER_US)
        events['t'] = times_from_base(time_base, offsets, encoding='libcaer')
        events['x'] = (data[valid] >> 17) & 0x7FFF
        events['y'] = (data[valid] >> 2) & 0x7FFF
        events['p'] = (data[valid] >> 1) & 1
        return events, empty_triggers()


def encode_libcaer(events: np.ndarray, *, time_base: int) -> bytes:
    """Encode events as a ``libcaer`` payload relative to ``time_base`` (ns).

    Times are truncated to microseconds; offsets past 2^31 us wrap as the sensor's do.
    """
    events = as_events(events)
    offsets_us = (events['t'] - time_base) // _NS_PER_US
    if events.size and (offsets_us.min() < 0 or np.any(np.diff(offsets_us) < 0)):
        msg = 'libcaer encoder needs non-decreasing event times at or after time_base'
        raise MessageAdapterError(msg)
    records = np.empty(events.size, dtype=_LIBCAER_RECORD)
    records['data'] = (
        (events['x'].astype(np.uint32) << 17) | (events['y'].astype(np.uint32) << 2)
        | ((events['p'] != 0).astype(np.uint32) << 1) | 1
    )
    records['ts'] = offsets_us % (1 << 31)
    return records.tobytes()


# libcaer_cmp word types (top 4 bits).
_TIME_HIGH, _TIME_LOW, _ADDR_X, _ADDR_Y, _VECT_BASE_Y, _VECT_8 = 0, 1, 2, 3, 4, 5


class LibcaerCmpDecoder:
    """Stateful decoder for ``libcaer_cmp`` packets of one stream."""

    def __init__(self) -> None:
        self.unknown_words = 0
        self._column = 0
        self._base_row = 0
        self._polarity = 0

    def reset(self) -> None:
        """Forget the carried column and vector base."""
        self._column = self._base_row = self._polarity = 0

    def decode(self, payload: np.ndarray, *, time_base: int, sensor_pixels: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Decode one packet's bytes to (events, no triggers) in sensor ns."""
        words = as_words(payload, encoding='libcaer_cmp')
        codes = words >> 12
        self.unknown_words += int(np.count_nonzero(codes > _VECT_8))
        is_vector = codes == _VECT_8
        stream = StateWords(words, codes, (codes == _ADDR_Y) | is_vector)
        is_high, is_low = stream.codes == _TIME_HIGH, stream.codes == _TIME_LOW
        is_column, is_base = stream.codes == _ADDR_X, stream.codes == _VECT_BASE_Y
        highs = state_table(0, np.compress(is_high, stream.data).astype(np.int64) << 12)  # time restarts each packet
        lows = state_table(0, np.compress(is_low, stream.data))
        columns = state_table(self._column, np.compress(is_column, stream.data) & 0x7FF)
        emitted = words.take(stream.emit_index)
        data = (emitted & 0x0FFF).astype(np.int64)
        advance = np.where(emitted >> 12 == _VECT_8, 8, 0)
        advanced = np.concatenate((np.zeros(1, dtype=np.int64), np.cumsum(advance)))
        emitted_before_base = np.compress(is_base, stream.index) - np.flatnonzero(is_base)
        base_data = np.compress(is_base, stream.data).astype(np.int64)
        bases = state_table(self._base_row, (base_data & 0x7FF) - advanced[emitted_before_base])
        polarities = state_table(self._polarity, (base_data >> 11) & 1)
        (_, high_seen), (_, low_seen), (column_after, column_seen), (base_after, base_seen) = stream.positions(
            is_high, is_low, is_column, is_base)

        single = emitted >> 12 == _ADDR_Y
        owner, bit = expand_valid_bits(np.where(single, 1, data & 0xFF))
        per_word = np.empty(emitted.size, dtype=EVENT_DTYPE)
        per_word['t'] = times_from_base(time_base, (highs[high_seen] | lows[low_seen]) * _NS_PER_US,
                                        encoding='libcaer_cmp')
        per_word['x'] = columns[column_seen]
        per_word['y'] = np.where(single, data & 0x7FF, bases[base_seen] + advanced[:-1])
        per_word['p'] = np.where(single, (data >> 11) & 1, polarities[base_seen])
        events = per_word.take(owner)
        events['y'] += bit.astype(np.uint16)
        if words.size:
            self._column = int(columns[column_after[-1]]) if column_after.size else self._column
            final = int(base_after[-1]) if base_after.size else 0
            self._base_row = int(bases[final] + advanced[-1])
            self._polarity = int(polarities[final])
        return events, empty_triggers()
