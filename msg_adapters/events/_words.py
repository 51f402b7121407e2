"""Vectorized state tracking for word-stream event encodings (EVT 3.0, libcaer_cmp).

Such encodings are sequences of 16-bit words where most words set a state variable
(time, row, column, vector base) and event words emit at the current state. A per-word
loop in Python is far too slow, so each state variable is forward-filled over word
positions with a cumulative maximum, and multi-event "vector" words are expanded from
their valid-bit masks in one pass.
"""

from __future__ import annotations

import numpy as np

from msg_adapters.errors import MessageAdapterError

__all__ = ['expand_valid_bits', 'fill_positions', 'as_words']


def as_words(payload: np.ndarray, *, encoding: str) -> np.ndarray:
    """View a uint8 payload as little-endian 16-bit words, or raise for an odd size."""
    if payload.size % 2:
        msg = f'{encoding} EventPacket.events has {payload.size} bytes; expected whole 16-bit words'
        raise MessageAdapterError(msg)
    if not payload.flags.c_contiguous:
        payload = np.ascontiguousarray(payload)
    return payload.view('<u2')


def fill_positions(mask: np.ndarray) -> np.ndarray:
    """For each word: 1 + the rank among ``mask`` words of the last one at or before it.

    0 where no ``mask`` word precedes, so indexing ``concatenate(([carried], values))``
    with the result gives each word the state carried over from the previous packet or
    set by the last state word.
    """
    positions = np.zeros(mask.size, dtype=np.intp)
    positions[mask] = np.arange(1, np.count_nonzero(mask) + 1)
    return np.maximum.accumulate(positions)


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
