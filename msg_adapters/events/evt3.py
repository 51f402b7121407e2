"""Prophesee EVT 3.0 payloads (``evt3`` EventPackets): vectorized decoder and encoder.

EVT 3.0 is a stream of 16-bit little-endian words whose top 4 bits name the word type;
most words only update decoder state (time high / low, row, vector base column), and
event words emit events at the current state. Instead of a per-word loop, the decoder
classifies all words of a packet at once and forward-fills each state variable with a
cumulative maximum over word positions (position 0 stands for the state that the
previous packet left); vector words expand through ``np.unpackbits``.

Time is microseconds: 12 high bits (TIME_HIGH) and 12 low bits (TIME_LOW) form a 24-bit
counter that wraps every 2^24 us (16.8 s). A TIME_HIGH smaller than the previous one by
more than :data:`ROLLOVER_MIN_DISTANCE` counts as a wrap (sensors sometimes step back a
little without wrapping); decoded sensor time is therefore relative to the stream start
modulo the first wrap, and the time policy, not the codec, maps it to ROS time. Events
before the stream's first TIME_HIGH + TIME_LOW pair have no valid time and are dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from msg_adapters.errors import MessageAdapterError
from msg_adapters.events._words import as_words, expand_valid_bits, fill_positions
from msg_adapters.events.dtype import EVENT_DTYPE, TRIGGER_DTYPE, as_events

__all__ = ['EVT3_MAX_COORDINATE', 'Evt3Decoder', 'ROLLOVER_MIN_DISTANCE', 'encode_evt3']

# Word types (top 4 bits).
_ADDR_Y, _ADDR_X, _VECT_BASE_X, _VECT_12, _VECT_8 = 0x0, 0x2, 0x3, 0x4, 0x5
_TIME_LOW, _CONTINUED_4, _TIME_HIGH, _PADDING, _EXT_TRIGGER = 0x6, 0x7, 0x8, 0x9, 0xA
_OTHERS, _CONTINUED_12 = 0xE, 0xF
_KNOWN_CODES = np.zeros(16, dtype=bool)
_KNOWN_CODES[[_ADDR_Y, _ADDR_X, _VECT_BASE_X, _VECT_12, _VECT_8, _TIME_LOW, _CONTINUED_4, _TIME_HIGH,
              _PADDING, _EXT_TRIGGER, _OTHERS, _CONTINUED_12]] = True

#: TIME_HIGH steps back by at most this much (4.096 ms units) without a wrap.
ROLLOVER_MIN_DISTANCE = 10
#: Coordinates are 11-bit fields.
EVT3_MAX_COORDINATE = 2047
_NS_PER_US = 1000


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
    unknown type are counted in :attr:`unknown_words` and skipped.
    """

    def __init__(self) -> None:
        self._state = _Evt3State()
        self.unknown_words = 0

    def reset(self) -> None:
        """Forget the stream state (time, row, vector base), as after a camera restart."""
        self._state = _Evt3State()

    def decode(self, payload: np.ndarray, *, time_base: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Decode one packet's bytes; ``time_base`` is unused by EVT 3.0."""
        del time_base  # the stream carries its own time
        words = as_words(payload, encoding='evt3')
        codes = words >> 12
        data = words & 0x0FFF
        state = self._state
        self.unknown_words += int(np.count_nonzero(~_KNOWN_CODES[codes]))

        is_high = codes == _TIME_HIGH
        is_low = codes == _TIME_LOW
        active = self._active_mask(is_high, is_low)
        high_values = self._high_values(data[is_high].astype(np.int64))
        low_values = data[is_low].astype(np.int64)
        high_at = np.concatenate(([state.high], high_values))
        low_at = np.concatenate(([state.low], low_values))
        high_pos = fill_positions(is_high)
        low_pos = fill_positions(is_low)

        is_y = (codes == _ADDR_Y) & active
        y_at = np.concatenate(([state.y], data[is_y] & 0x7FF))
        y_pos = fill_positions(is_y)

        # Vector base column: VECT_BASE_X sets it, each VECT_12 / VECT_8 advances it.
        is_base = (codes == _VECT_BASE_X) & active
        is_v12 = (codes == _VECT_12) & active
        is_v8 = (codes == _VECT_8) & active
        advance = np.where(is_v12, 12, 0) + np.where(is_v8, 8, 0)
        advanced_before = np.cumsum(advance) - advance
        base_at = np.concatenate(([state.base_x], (data[is_base] & 0x7FF) - advanced_before[is_base]))
        base_polarity_at = np.concatenate(([state.polarity], (data[is_base] >> 11) & 1))
        base_pos = fill_positions(is_base)

        is_single = (codes == _ADDR_X) & active
        emitting = np.flatnonzero(is_single | is_v12 | is_v8)
        events = self._expand(
            emitting, codes, data, is_single,
            time_us=high_at[high_pos[emitting]] | low_at[low_pos[emitting]],
            y=y_at[y_pos[emitting]],
            base=base_at[base_pos[emitting]] + advanced_before[emitting],
            base_polarity=base_polarity_at[base_pos[emitting]],
        )
        triggering = np.flatnonzero((codes == _EXT_TRIGGER) & active)
        triggers = np.empty(triggering.size, dtype=TRIGGER_DTYPE)
        triggers['t'] = (high_at[high_pos[triggering]] | low_at[low_pos[triggering]]) * _NS_PER_US
        triggers['edge'] = data[triggering] & 1
        triggers['id'] = (data[triggering] >> 8) & 0xF

        if words.size:
            state.high, state.low, state.y = int(high_at[high_pos[-1]]), int(low_at[low_pos[-1]]), int(y_at[-1])
            state.base_x = int(base_at[base_pos[-1]] + advanced_before[-1] + advance[-1])
            state.polarity = int(base_polarity_at[-1])
        return events, triggers

    def _active_mask(self, is_high: np.ndarray, is_low: np.ndarray) -> np.ndarray:
        """Words that may emit or set row/column state: all once the time is valid."""
        state = self._state
        if state.valid:
            return np.ones(is_high.size, dtype=bool)
        highs = np.flatnonzero(is_high)
        first_high = 0 if state.seen_high else (int(highs[0]) if highs.size else is_high.size)
        state.seen_high = state.seen_high or highs.size > 0
        lows = np.flatnonzero(is_low[first_high:])
        start = is_high.size if lows.size == 0 else first_high + int(lows[0]) + 1
        state.valid = lows.size > 0
        active = np.zeros(is_high.size, dtype=bool)
        active[start:] = True
        return active

    def _high_values(self, fields: np.ndarray) -> np.ndarray:
        """(wraps << 24) | (field << 12) for each TIME_HIGH field, counting wraps."""
        state = self._state
        if fields.size == 0:
            return fields
        previous = np.concatenate(([state.last_high], fields[:-1]))
        wrapped = (previous >= 0) & (previous - fields > ROLLOVER_MIN_DISTANCE)
        wraps = (state.high >> 24) + np.cumsum(wrapped)
        values = (wraps << 24) | (fields << 12)
        state.last_high = int(fields[-1])
        return values

    @staticmethod
    def _expand(
        emitting: np.ndarray, codes: np.ndarray, data: np.ndarray, is_single: np.ndarray, *,
        time_us: np.ndarray, y: np.ndarray, base: np.ndarray, base_polarity: np.ndarray,
    ) -> np.ndarray:
        """Events of the emitting words, in word order (a vector word: its set bits, low first)."""
        single = is_single[emitting]
        word_data = data[emitting]
        valid_bits = np.where(single, 1, np.where(codes[emitting] == _VECT_12, word_data, word_data & 0xFF))
        owner, bit = expand_valid_bits(valid_bits)
        events = np.empty(owner.size, dtype=EVENT_DTYPE)
        events['t'] = time_us[owner] * _NS_PER_US
        events['x'] = np.where(single, word_data & 0x7FF, base)[owner] + bit
        events['y'] = y[owner]
        events['p'] = np.where(single, (word_data >> 11) & 1, base_polarity)[owner]
        return events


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
