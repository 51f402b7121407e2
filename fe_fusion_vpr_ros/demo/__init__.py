"""The demo wing, on top of everything: ``fe-fusion-vpr demo`` and ``live-demo`` (``./scripts/demo.sh``).

- :mod:`.demo`: simulate drives, train, map and query them with the offline tools' path,
  untrained against trained (the README's main job);
- :mod:`.live_demo`: the same drives live over DDS (``play`` -> ``vpr_node`` -> a listener),
  judged against the simulator's ground truth.

It uses the tools (``simulate``) and the rclpy node's helpers (child processes), so it sits
above both; nothing imports it but :mod:`fe_fusion_vpr_ros.cli` (by name) and the benchmarks.
"""

from __future__ import annotations

__all__: list[str] = []
