"""``builtin_interfaces/Time`` (ROS 2) and ROS 1 ``time`` objects -> int nanoseconds."""

from __future__ import annotations

from typing import Any

__all__ = ['stamp_to_ns']

_NS_PER_S = 1_000_000_000


def stamp_to_ns(stamp: Any) -> int:
    """Nanoseconds of a stamp with ``sec``/``nanosec`` (ROS 2) or ``secs``/``nsec`` (ROS 1)."""
    nanosec = getattr(stamp, 'nanosec', None)
    if nanosec is None:
        nanosec = stamp.nsec  # ROS 1 style time objects
    sec = stamp.sec if hasattr(stamp, 'sec') else stamp.secs
    return int(sec) * _NS_PER_S + int(nanosec)
