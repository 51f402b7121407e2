"""``fe-fusion-vpr demo``: the end-to-end path on built-in data, as far as it exists.

Preliminary: the simulator, network and place database are not built yet. Until they
are, the demo exercises what exists for real: it renders a synthetic test pattern in
every supported raw and compressed encoding, runs it through the image adapters the node
uses, and reports that each conversion recovers the pattern.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from types import SimpleNamespace

import numpy as np

from msg_adapters import image_fields, message_to_gray

__all__ = ['main']

_DEMO_ENCODINGS = ('mono8', 'mono16', 'rgb8', 'bgr8', 'rgba8', 'bgra8')


def _test_pattern(height: int = 260, width: int = 346) -> np.ndarray:
    """A DAVIS346-sized gray gradient with a bright square, values in [0, 1]."""
    yy, xx = np.mgrid[0:height, 0:width]
    pattern = (xx / (width - 1) * 0.6 + yy / (height - 1) * 0.2).astype(np.float32)
    pattern[100:160, 150:210] = 1.0
    return pattern


def _as_encoding(gray: np.ndarray, encoding: str) -> np.ndarray:
    scale = 65535 if encoding.endswith('16') else 255
    values = np.round(gray * scale).astype(np.uint16 if scale == 65535 else np.uint8)
    channels = {'mono8': 1, 'mono16': 1, 'rgb8': 3, 'bgr8': 3, 'rgba8': 4, 'bgra8': 4}[encoding]
    if channels == 1:
        return values
    stacked = np.repeat(values[..., None], channels, axis=2)
    if channels == 4:
        stacked[..., 3] = 255
    return stacked


def main(argv: Sequence[str] | None = None) -> int:
    """Run the demo; returns 0 when every conversion recovers the pattern."""
    parser = argparse.ArgumentParser(prog='fe-fusion-vpr demo', description=__doc__)
    parser.parse_args(list(argv or []))
    print('fe-fusion-vpr demo (preliminary: image-adapter path only; simulator, network and '
          'database are not built yet)')
    pattern = _test_pattern()
    worst = 0.0
    for encoding in _DEMO_ENCODINGS:
        msg = SimpleNamespace(**image_fields(_as_encoding(pattern, encoding), encoding))
        gray = message_to_gray(msg)
        error = float(np.abs(gray - pattern).max())
        worst = max(worst, error)
        print(f'  {encoding:<7} {msg.width}x{msg.height} -> gray, max abs error {error:.4f}')
    ok = worst < 0.01
    print('demo result:', 'OK' if ok else f'FAILED (max error {worst:.4f})')
    return 0 if ok else 1
