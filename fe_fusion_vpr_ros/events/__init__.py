"""Event frames synchronized to image stamps (ROS-free).

:class:`EventFrameBuilder` buffers decoded events and returns, for each image stamp,
the ON/OFF count frame of the events in (t_{i-1}, t_i] (the paper's choice) or in a fixed
window before t_i, with bounded latency and memory; :func:`accumulate_counts` is its
vectorized histogram. :mod:`fe_fusion_vpr_ros.preprocess` maps frames to network input.

Typical wiring (node or bag tool; ``now_ns`` is the caller's clock)::

    decoder, to_ros = msg_adapters.EventStreamDecoder(), msg_adapters.SensorToRosTime()
    builder = EventFrameBuilder(FrameBuilderConfig(width=346, height=260))
    # on each event message:
    builder.add_events(to_ros.to_ros(decoder.decode(msg), decoder.last_header))
    # on each image:
    builder.add_image(image_stamp_ns, now_ns=now_ns)
    # after either:
    for frame in builder.poll(now_ns):
        events_input = preprocessor.events(frame.counts)  # (2, H, W) float32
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
