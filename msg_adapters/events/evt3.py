"""Prophesee EVT 3.0 payloads (``evt3`` EventPackets): vectorized decoder and encoder.

EVT 3.0 is a stream of 16-bit little-endian words whose top 4 bits name the word type;
most words only update decoder state (time high / low, row, vector base column), and
event words emit events at the current state. Instead of a per-word loop, the decoder
classifies all words of a packet at once, separates state words from emitting words,
forward-fills each state variable over the state words (a cumulative count of its words
indexes a table whose entry 0 is the state the previous packet left) and expands vector
words through ``np.unpackbits`` (see :mod:`msg_adapters.events._words`).

Time is microseconds: 12 high bits (TIME_HIGH) and 12 low bits (TIME_LOW) form a 24-bit
counter that wraps every 2^24 us (16.8 s). A TIME_HIGH smaller than the previous one by
more than :data:`ROLLOVER_MIN_DISTANCE` counts as a wrap (sensors sometimes step back a
little without wrapping); decoded sensor time is therefore relative to the stream start
modulo the first wrap, and the time policy, not the codec, maps it to ROS time. Events
before the stream's first TIME_HIGH + TIME_LOW pair have no valid time and are dropped.

A VECT_12 word of 2 bytes expands to up to 12 events (13 bytes each, more while they are
built), so a hostile packet of vector words would take about 100x its size in memory.
Before expanding, the decoder counts the events a packet claims (the valid bits of its
vector words) and refuses, with :class:`MessageAdapterError`, a packet claiming more than
a sensor can emit: one event per pixel per microsecond tick, that is ``sensor_pixels``
(the sensor size when the caller knows it, else the 2048 x 2048 of 11-bit coordinates)
times the distinct times its events carry. The refused events are counted in
:attr:`Evt3Decoder.refused_events`; the packet's time and row words still advance the
stream, so the next packet decodes as it would have.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from msg_adapters.errors import MessageAdapterError
from msg_adapters.events._words import StateWords, as_words, expand_valid_bits, state_table
from msg_adapters.events.dtype import EVENT_DTYPE, MAX_TIME_NS, TRIGGER_DTYPE, as_events

__all__ = ['EVT3_MAX_COORDINATE', 'EVT3_MAX_PIXELS', 'Evt3Decoder', 'ROLLOVER_MIN_DISTANCE', 'encode_evt3']

# Word types (top 4 bits).
_ADDR_Y, _ADDR_X, _VECT_BASE_X, _VECT_12, _VECT_8 = 0x0, 0x2, 0x3, 0x4, 0x5
_TIME_LOW, _CONTINUED_4, _TIME_HIGH, _PADDING, _EXT_TRIGGER = 0x6, 0x7, 0x8, 0x9, 0xA
_OTHERS, _CONTINUED_12 = 0xE, 0xF
# Every other type (1, 11, 12, 13) is unknown: counted and skipped. OTHERS, CONTINUED and
# padding words carry no change-detection events and are skipped silently.

_VECTOR_ADVANCE = np.zeros(16, dtype=np.int64)  # columns a vector word moves the base on
_VECTOR_ADVANCE[[_VECT_12, _VECT_8]] = 12, 8

#: TIME_HIGH steps back by at most this much (4.096 ms units) without a wrap.
ROLLOVER_MIN_DISTANCE = 10
#: Coordinates are 11-bit fields.
EVT3_MAX_COORDINATE = 2047
#: Pixels a packet's events are bounded by when the sensor size is unknown: all 11-bit coordinates.
EVT3_MAX_PIXELS = (EVT3_MAX_COORDINATE + 1) ** 2
_VALID_BITS = np.array([bin(mask).count('1') for mask in range(1 << 12)], dtype=np.int64)  # popcount of 12 bits
_NS_PER_US = 1000
# Wraps of the 24-bit microsecond counter after which times overflow int64 ns (about 290
# years of sensor time; reached only by a hostile stream of wrapping TIME_HIGH words).
_MAX_WRAPS = MAX_TIME_NS // (_NS_PER_US << 24) - 1


@dataclass
class _Evt3State:
    valid: bool = False       # a TIME_HIGH then a TIME_LOW has been seen
    seen_high: bool = False
    last_high: int = -1       # last TIME_HIGH field (12 bits), -1 before the first
    high: int = 0             # (wraps << 24) | (last_high << 12)
    low: int = 0
    y: int = 0
    base_x: int = 0
    polarity: int = 0


class Evt3Decoder:
    """Stateful EVT 3.0 decoder for one stream: feed its packets in order.

    ``decode`` returns (events, triggers) with times in sensor nanoseconds. Words of an
    unknown type are counted in :attr:`unknown_words` and skipped; the events of packets
    refused for claiming more than the sensor can emit (module docstring) in
    :attr:`refused_events`.
    """

    def __init__(self) -> None:
        self._state = _Evt3State()
        self.unknown_words = 0
        self.refused_events = 0

    def reset(self) -> None:
        """Forget the stream state (time, row, vector base), as after a camera restart."""
        self._state = _Evt3State()

    def decode(self, payload: np.ndarray, *, time_base: int = 0,
               sensor_pixels: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Decode one packet's bytes; ``time_base`` is unused by EVT 3.0.

        ``sensor_pixels`` (width x height; 0: unknown, :data:`EVT3_MAX_PIXELS`) bounds the
        events per distinct time; a packet claiming more raises :class:`MessageAdapterError`.
        """
        del time_base  # the stream carries its own time
        words = as_words(payload, encoding='evt3')
        codes = words >> 12
        # Unknown word types are 1 and 11..13 (uint16 subtraction wraps the small codes away).
        self.unknown_words += int(np.count_nonzero(codes == 1) + np.count_nonzero(codes - np.uint16(11) < 3))
        if not self._state.valid:
            start = self._skip_to_valid_time(words, codes)
            words, codes = words[start:], codes[start:]
        if words.size == 0:
            return np.zeros(0, dtype=EVENT_DTYPE), np.zeros(0, dtype=TRIGGER_DTYPE)
        return self._decode_valid(words, codes, sensor_pixels if sensor_pixels > 0 else EVT3_MAX_PIXELS)

    def _skip_to_valid_time(self, words: np.ndarray, codes: np.ndarray) -> int:
        """Index after the first TIME_LOW that follows a TIME_HIGH; takes time state up to it."""
        state = self._state
        first_high = 0
        if not state.seen_high:
            is_high = codes == _TIME_HIGH
            first_high = int(np.argmax(is_high)) if is_high.any() else codes.size
        is_low = codes[first_high:] == _TIME_LOW
        found_low = bool(is_low.any())
        start = first_high + int(np.argmax(is_low)) + 1 if found_low else codes.size
        prefix_highs = np.flatnonzero(codes[:start] == _TIME_HIGH)
        if prefix_highs.size:
            state.seen_high = True
            state.high = int(self._high_values((words[prefix_highs] & 0x0FFF).astype(np.int64))[-1])
        if found_low:
            state.valid = True
            state.low = int(words[start - 1] & 0x0FFF)
        return start

    def _decode_valid(self, words: np.ndarray, codes: np.ndarray, pixels: int) -> tuple[np.ndarray, np.ndarray]:
        state = self._state
        emitting = codes == _ADDR_X
        vectors = (codes == _VECT_12) | (codes == _VECT_8)
        has_vectors = bool(vectors.any())
        if has_vectors:
            emitting |= vectors
        stream = StateWords(words, codes, emitting)
        is_high = stream.codes == _TIME_HIGH
        is_low = stream.codes == _TIME_LOW
        is_row = stream.codes == _ADDR_Y
        highs = state_table(state.high, self._high_values(np.compress(is_high, stream.data).astype(np.int64)))
        lows = state_table(state.low, np.compress(is_low, stream.data))
        rows = state_table(state.y, np.compress(is_row, stream.data) & 0x7FF)
        (high_after, high_seen), (low_after, low_seen), (_, row_seen) = stream.positions(is_high, is_low, is_row)
        time_us = highs[high_seen] | lows[low_seen]
        emitted = words.take(stream.emit_index)
        if has_vectors:
            self._check_expansion(emitted, time_us, pixels, words.size, stream, (highs, lows, rows))

        is_trigger = stream.codes == _EXT_TRIGGER
        triggers = np.empty(int(np.count_nonzero(is_trigger)), dtype=TRIGGER_DTYPE)
        if triggers.size:
            triggers['t'] = (highs[high_after[is_trigger]] | lows[low_after[is_trigger]]) * _NS_PER_US
            triggers['edge'] = np.compress(is_trigger, stream.data) & 1
            triggers['id'] = (np.compress(is_trigger, stream.data) >> 8) & 0xF

        if has_vectors:
            events = self._expand_vectors(stream, emitted, time_us, rows[row_seen])
        else:
            events = np.empty(emitted.size, dtype=EVENT_DTYPE)
            events['t'] = time_us * _NS_PER_US
            events['x'] = emitted & 0x7FF
            events['y'] = rows[row_seen]
            events['p'] = (emitted >> 11) & 1
            self._take_last_base(stream)
        state.high, state.low, state.y = int(highs[-1]), int(lows[-1]), int(rows[-1])
        return events, triggers

    def _check_expansion(self, emitted: np.ndarray, time_us: np.ndarray, pixels: int, word_count: int,
                         stream: StateWords, tables: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
        """Refuse a packet whose events outnumber ``pixels`` per distinct time (module docstring)."""
        codes = emitted >> 12
        masks = np.where(codes == _VECT_8, emitted & 0xFF, emitted & 0x0FFF)
        claimed = int(np.where(codes == _ADDR_X, 1, _VALID_BITS[masks]).sum())
        ticks = 1 + int(np.count_nonzero(np.diff(time_us))) if time_us.size else 0
        bound = pixels * ticks
        if claimed <= bound:
            return
        # The time, row and vector base words stay in effect: the stream goes on from this packet's end.
        state = self._state
        state.high, state.low, state.y = (int(table[-1]) for table in tables)
        self._take_last_base(stream)
        self.refused_events += claimed
        msg = (f'evt3 EventPacket.events: {word_count} words claim {claimed} events at {ticks} distinct time(s); '
               f'expected at most one event per pixel per microsecond, {pixels} pixels x {ticks} = '
               f'{bound}; the packet is refused')
        raise MessageAdapterError(msg)

    def _take_last_base(self, stream: StateWords) -> None:
        """Carry the packet's last VECT_BASE_X (column and polarity) into the next packet."""
        is_base = stream.codes == _VECT_BASE_X
        if is_base.any():
            last_base = int(np.compress(is_base, stream.data)[-1])
            self._state.base_x, self._state.polarity = last_base & 0x7FF, (last_base >> 11) & 1

    def _expand_vectors(
        self, stream: StateWords, emitted: np.ndarray, time_us: np.ndarray, row: np.ndarray,
    ) -> np.ndarray:
        """Events of a packet with vector words: VECT_BASE_X sets a base, each vector advances it."""
        state = self._state
        codes = emitted >> 12
        data = (emitted & 0x0FFF).astype(np.int64)
        advance = _VECTOR_ADVANCE[codes]
        advanced = np.concatenate((np.zeros(1, dtype=np.int64), np.cumsum(advance)))
        is_base = stream.codes == _VECT_BASE_X
        emitted_before_base = np.compress(is_base, stream.index) - np.flatnonzero(is_base)
        base_data = np.compress(is_base, stream.data).astype(np.int64)
        bases = state_table(state.base_x, (base_data & 0x7FF) - advanced[emitted_before_base])
        polarities = state_table(state.polarity, (base_data >> 11) & 1)
        ((base_after, base_seen),) = stream.positions(is_base)
        single = codes == _ADDR_X
        valid_bits = np.where(single, 1, np.where(codes == _VECT_12, data, data & 0xFF))
        owner, bit = expand_valid_bits(valid_bits)
        # One record per emitting word, copied once per event it emits: a single gather.
        per_word = np.empty(emitted.size, dtype=EVENT_DTYPE)
        per_word['t'] = time_us * _NS_PER_US
        per_word['x'] = np.where(single, data & 0x7FF, bases[base_seen] + advanced[:-1])
        per_word['y'] = row
        per_word['p'] = np.where(single, (data >> 11) & 1, polarities[base_seen])
        events = per_word.take(owner)
        events['x'] += bit.astype(np.uint16)
        final = int(base_after[-1]) if base_after.size else 0
        state.base_x = int(bases[final] + advanced[-1])
        state.polarity = int(polarities[final])
        return events

    def _high_values(self, fields: np.ndarray) -> np.ndarray:
        """(wraps << 24) | (field << 12) for each TIME_HIGH field, counting wraps."""
        state = self._state
        if fields.size == 0:
            return fields
        previous = np.concatenate(([state.last_high], fields[:-1]))
        wrapped = (previous >= 0) & (previous - fields > ROLLOVER_MIN_DISTANCE)
        wraps = (state.high >> 24) + np.cumsum(wrapped)
        if int(wraps[-1]) > _MAX_WRAPS:  # raised before any state changes: the stream goes on
            msg = f'evt3 EventPacket.events: {int(wraps[-1])} time wraps overflow int64 nanoseconds'
            raise MessageAdapterError(msg)
        values = (wraps << 24) | (fields << 12)
        state.last_high = int(fields[-1])
        return values


def encode_evt3(events: np.ndarray, *, triggers: np.ndarray | None = None) -> bytes:
    """Encode time-sorted events (and optional triggers) as an EVT 3.0 payload.

    Times are truncated to microseconds and stored modulo 2^24 us; the payload starts with
    TIME_HIGH + TIME_LOW and repeats TIME_HIGH for every 4.096 ms step (as sensors do), so
    a stream of payloads decodes with :class:`Evt3Decoder` across wraps. Every event is an
    ADDR_X word (after ADDR_Y when the row changes). Returns the bytes for
    ``EventPacket.events`` with encoding ``'evt3'``.
    """
    events = as_events(events)
    times = events['t'] // _NS_PER_US
    if events.size and (events['x'].max() > EVT3_MAX_COORDINATE or events['y'].max() > EVT3_MAX_COORDINATE):
        msg = f'evt3 coordinates are 11-bit: x and y must be <= {EVT3_MAX_COORDINATE}'
        raise MessageAdapterError(msg)
    is_cd = np.ones(events.size, dtype=bool)
    payload_word = (0x2000 | (events['p'].astype(np.uint16) != 0) << 11 | events['x']).astype(np.uint16)
    row = events['y'].astype(np.int64)
    if triggers is not None and len(triggers):
        triggers = np.asarray(triggers, dtype=TRIGGER_DTYPE)
        times = np.concatenate((times, triggers['t'] // _NS_PER_US))
        is_cd = np.concatenate((is_cd, np.zeros(triggers.size, dtype=bool)))
        trigger_word = 0xA000 | (triggers['id'].astype(np.uint16) & 0xF) << 8 | (triggers['edge'] & 1)
        payload_word = np.concatenate((payload_word, trigger_word.astype(np.uint16)))
        row = np.concatenate((row, np.full(triggers.size, -1)))
        order = np.argsort(times, kind='stable')
        times, is_cd, payload_word, row = times[order], is_cd[order], payload_word[order], row[order]
    if times.size == 0:
        return b''
    if times[0] < 0 or np.any(np.diff(times) < 0):
        msg = 'evt3 encoder needs events (and triggers) with non-negative, non-decreasing times'
        raise MessageAdapterError(msg)
    high = times >> 12
    low = times & 0xFFF
    high_steps = np.diff(high, prepend=high[0] - 1)
    new_low = (high_steps > 0) | (np.diff(low, prepend=-1) != 0)
    cd_rows = row[is_cd]
    row_changes = np.zeros(times.size, dtype=bool)
    row_changes[is_cd] = np.diff(cd_rows, prepend=-1) != 0
    sizes = high_steps + new_low + row_changes + 1
    ends = np.cumsum(sizes)
    starts = ends - sizes
    words = np.empty(int(ends[-1]), dtype='<u2')
    high_owner = np.repeat(np.arange(times.size), high_steps)
    high_rank = np.arange(high_owner.size) - np.repeat(np.cumsum(high_steps) - high_steps, high_steps)
    high_field = high[high_owner] - high_steps[high_owner] + 1 + high_rank
    words[starts[high_owner] + high_rank] = 0x8000 | (high_field & 0xFFF)
    low_at = np.flatnonzero(new_low)
    words[starts[low_at] + high_steps[low_at]] = 0x6000 | low[low_at]
    row_at = np.flatnonzero(row_changes)
    words[starts[row_at] + high_steps[row_at] + new_low[row_at]] = row[row_at] & 0x7FF
    words[ends - 1] = payload_word
    return words.tobytes()
