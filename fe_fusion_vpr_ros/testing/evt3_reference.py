"""Slow, obvious reference implementations, for tests and benchmarks only.

The vectorized codecs are checked against these word-by-word loops (written straight
from the EVT 3.0 description) on sensor-like synthetic streams, and the benchmark
reports its speed-up over them. Nothing on a hot path uses this module.
"""

from __future__ import annotations

import numpy as np

__all__ = ['evt3_reference_decode', 'synthetic_evt3_words']


def evt3_reference_decode(payload: bytes, state: dict[str, int] | None = None) -> list[tuple[int, int, int, int]]:
    """Decode EVT 3.0 word by word; returns (t ns, x, y, p) tuples. ``state`` carries over."""
    s = state if state is not None else {}
    for key, value in (('valid', 0), ('seen_high', 0), ('last_high', -1), ('high', 0), ('low', 0),
                       ('y', 0), ('base', 0), ('pol', 0)):
        s.setdefault(key, value)
    events = []
    for word in np.frombuffer(payload, dtype='<u2').tolist():
        code, data = word >> 12, word & 0xFFF
        if code == 0x8:
            if s['last_high'] >= 0 and s['last_high'] - data > 10:
                s['high'] += 1 << 24
            s['high'] = (s['high'] >> 24 << 24) | (data << 12)
            s['last_high'] = data
            s['seen_high'] = 1
        elif code == 0x6:
            s['low'] = data
            s['valid'] = s['valid'] or s['seen_high']
        elif not s['valid']:
            continue
        elif code == 0x0:
            s['y'] = data & 0x7FF
        elif code == 0x2:
            events.append(((s['high'] | s['low']) * 1000, data & 0x7FF, s['y'], data >> 11 & 1))
        elif code == 0x3:
            s['base'], s['pol'] = data & 0x7FF, data >> 11 & 1
        elif code in (0x4, 0x5):
            width = 12 if code == 0x4 else 8
            for bit in range(width):
                if data >> bit & 1:
                    events.append(((s['high'] | s['low']) * 1000, s['base'] + bit, s['y'], s['pol']))
            s['base'] += width
    return events


def synthetic_evt3_words(rows: int, *, seed: int = 0, width: int = 1280, height: int = 720) -> np.ndarray:
    """A sensor-like EVT 3.0 word stream of ``rows`` row bursts, as uint16 words.

    Each burst: sometimes a new TIME_HIGH (every 4096 us), a TIME_LOW, an ADDR_Y, then a
    mix of single ADDR_X events and VECT_BASE_X + VECT_12 / VECT_8 runs, with the odd
    trigger, OTHERS and padding word, as Prophesee sensors emit in busy scenes.
    """
    rng = np.random.default_rng(seed)
    out: list[int] = []
    time_us = 0
    high = -1
    for _ in range(rows):
        time_us += int(rng.integers(0, 3))
        if time_us >> 12 != high:
            high = time_us >> 12
            out.append(0x8000 | (high & 0xFFF))
        out.append(0x6000 | (time_us & 0xFFF))
        out.append(int(rng.integers(0, height)))
        for _ in range(int(rng.integers(1, 4))):
            if rng.random() < 0.4:
                out.append(0x2000 | int(rng.integers(0, 2)) << 11 | int(rng.integers(0, width)))
                continue
            base = int(rng.integers(0, width - 40))
            out.append(0x3000 | int(rng.integers(0, 2)) << 11 | base)
            for _ in range(int(rng.integers(1, 4))):
                if rng.random() < 0.7:
                    out.append(0x4000 | int(rng.integers(1, 4096)))
                else:
                    out.append(0x5000 | int(rng.integers(1, 256)))
        extra = rng.random()
        if extra < 0.01:
            out.append(0xA000 | int(rng.integers(0, 2)))
        elif extra < 0.02:
            out += [0xE000 | 0x019, 0xF000]
        elif extra < 0.03:
            out.append(0x9000)
    return np.array(out, dtype='<u2')
