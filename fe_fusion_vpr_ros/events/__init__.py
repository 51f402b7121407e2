"""Event frames synchronized to image stamps (ROS-free).

:class:`EventFrameBuilder` buffers decoded events and returns, for each image stamp,
the ON/OFF count frame of the events in (t_{i-1}, t_i] (the paper's choice) or in a fixed
window before t_i, with bounded latency and memory; :func:`accumulate_counts` is its
vectorized histogram. :mod:`fe_fusion_vpr_ros.preprocess` maps frames to network input.
"""

from __future__ import annotations

from fe_fusion_vpr_ros.events.accumulate import accumulate_counts
from fe_fusion_vpr_ros.events.buffer import EventBuffer
from fe_fusion_vpr_ros.events.builder import BuilderStats, EventFrameBuilder
from fe_fusion_vpr_ros.events.config import WINDOW_MODES, EventFrame, EventFrameError, FrameBuilderConfig

__all__ = [
    'WINDOW_MODES',
    'BuilderStats',
    'EventBuffer',
    'EventFrame',
    'EventFrameBuilder',
    'EventFrameError',
    'FrameBuilderConfig',
    'accumulate_counts',
]
