"""Vectorized state tracking for word-stream event encodings (EVT 3.0, libcaer_cmp).

Such encodings are sequences of 16-bit words where most words set a state variable
(time, row, column, vector base) and event words emit at the current state. A per-word
loop in Python is far too slow, so the state words are separated from the emitting
words, each state variable is forward-filled over the state words only (a cumulative
count of its words indexes a table of its values), and multi-event "vector" words are
expanded from their valid-bit masks in one pass.
"""

from __future__ import annotations

import numpy as np

from msg_adapters.errors import MessageAdapterError

__all__ = ['StateWords', 'as_words', 'expand_valid_bits', 'state_table']


def as_words(payload: np.ndarray, *, encoding: str) -> np.ndarray:
    """View a uint8 payload as little-endian 16-bit words, or raise for an odd size."""
    if payload.size % 2:
        msg = f'{encoding} EventPacket.events has {payload.size} bytes; expected whole 16-bit words'
        raise MessageAdapterError(msg)
    if not payload.flags.c_contiguous:
        payload = np.ascontiguousarray(payload)
    return payload.view('<u2')


class StateWords:
    """The non-emitting words of a packet, and for each emitting word how many precede it.

    Emitting words (EVT 3.0 ADDR_X, VECT_12, VECT_8; libcaer_cmp ADDR_Y, VECT_8) never
    change state, so the state seen by an emitting word is the state after the last state
    word before it: counting those
    (``rank``) replaces a forward fill over every word by one over the state words.
    """

    def __init__(self, words: np.ndarray, codes: np.ndarray, emitting: np.ndarray) -> None:
        self.emit_index = np.flatnonzero(emitting)
        self.index = np.flatnonzero(~emitting)
        self.codes = codes.take(self.index)
        self.data = words.take(self.index) & 0x0FFF
        self.rank = self.emit_index - np.arange(self.emit_index.size)

    def positions(self, *masks: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """For each mask: table positions after each state word and as seen by each emitting word.

        Position 0 is the value carried in from the previous packet, position k the value
        set by the k-th state word selected by the mask. (One int32 cumulative sum per
        mask: packing several counters into one int64 sum measured slower.)
        """
        results = []
        for mask in masks:
            counts = np.empty(self.codes.size + 1, dtype=np.int32)
            counts[0] = 0
            np.cumsum(mask, dtype=np.int32, out=counts[1:])
            results.append((counts[1:], counts.take(self.rank)))
        return results


def state_table(carried: int, values: np.ndarray) -> np.ndarray:
    """Lookup table for :meth:`StateWords.positions`: the carried value, then ``values``."""
    table = np.empty(values.size + 1, dtype=np.int64)
    table[0] = carried
    table[1:] = values
    return table


def expand_valid_bits(valid_bits: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Expand per-word valid-bit masks (up to 16 bits) into one entry per set bit.

    Returns (owner, bit): the index of the emitting word and the bit position, in word
    order then bit order (low bit first), as the sensors define. The masks are unpacked
    to a (words, 16) bit matrix whose flat non-zero positions encode both at once.
    """
    masks = np.ascontiguousarray(valid_bits, dtype='<u2')
    bits = np.unpackbits(masks.view(np.uint8), bitorder='little')
    flat = np.flatnonzero(bits.view(bool))
    return flat >> 4, flat & 15
