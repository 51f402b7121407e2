"""``builtin_interfaces/Time`` (ROS 2) and ROS 1 ``time`` objects -> int nanoseconds.

A stamp is checked where it enters: ``sec`` must not be negative (a time before the Unix
epoch is no sensor time, and rclpy refuses to publish one) and ``nanosec`` must be below
one second (``nanosec = 2^32 - 1`` would shift the stamp by 4.3 s). Anything else raises
:class:`MessageAdapterError` naming the field, so a live node counts and skips the
message instead of storing a place that no later query can publish.
"""

from __future__ import annotations

from typing import Any

from msg_adapters.errors import MessageAdapterError

__all__ = ['MAX_STAMP_NS', 'NS_PER_S', 'checked_stamp_ns', 'stamp_to_ns']

#: Nanoseconds per second: the one definition every module uses for stamps and durations.
NS_PER_S = 1_000_000_000
#: The newest stamp a ``place_stamp_sec`` (uint32) field of the candidates cloud can carry.
MAX_STAMP_NS = (2**32) * NS_PER_S - 1


def checked_stamp_ns(sec: int, nanosec: int, what: str = 'header.stamp') -> int:
    """``sec`` * 1e9 + ``nanosec``, or :class:`MessageAdapterError` naming ``what`` when out of range."""
    sec, nanosec = int(sec), int(nanosec)
    if sec < 0 or not 0 <= nanosec < NS_PER_S:
        msg = (f'{what}: sec {sec}, nanosec {nanosec}; expected a time since the Unix epoch '
               f'(sec >= 0 and 0 <= nanosec < {NS_PER_S})')
        raise MessageAdapterError(msg)
    return sec * NS_PER_S + nanosec


def stamp_to_ns(stamp: Any, what: str = 'header.stamp') -> int:
    """Nanoseconds of a stamp with ``sec``/``nanosec`` (ROS 2) or ``secs``/``nsec`` (ROS 1), checked.

    ``what`` names the field in the error raised for a stamp before the epoch or a
    ``nanosec`` of a second or more (see the module docstring).
    """
    nanosec = getattr(stamp, 'nanosec', None)
    if nanosec is None:
        nanosec = stamp.nsec  # ROS 1 style time objects
    sec = stamp.sec if hasattr(stamp, 'sec') else stamp.secs
    return checked_stamp_ns(sec, nanosec, what)
