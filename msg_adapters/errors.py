"""The one error type raised by every adapter in this package."""

from __future__ import annotations

__all__ = ['MessageAdapterError']


class MessageAdapterError(ValueError):
    """A ROS message could not be converted: names the field and what was expected."""
