"""The rclpy layer: thin nodes that wire topics to the ROS-free core (below the tools and the demo wing)."""

from __future__ import annotations

__all__: list[str] = []
