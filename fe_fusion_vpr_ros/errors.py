"""Error hierarchy of the ROS-free core.

Every error the core raises on bad input derives from :class:`FeFusionVprError`, so a
caller (the node's callbacks, the CLI) can catch one type, log it and go on. Errors from
``msg_adapters`` are :class:`msg_adapters.MessageAdapterError`; :data:`RECOVERABLE_ERRORS`
groups both for callback boundaries.
"""

from __future__ import annotations

from msg_adapters.errors import MessageAdapterError

__all__ = [
    'BagError',
    'ConfigError',
    'FeFusionVprError',
    'RECOVERABLE_ERRORS',
]


class FeFusionVprError(Exception):
    """Root of every error raised by fe_fusion_vpr_ros on bad input or state."""


class ConfigError(FeFusionVprError):
    """A configuration value (YAML, parameter, CLI flag) is missing or invalid."""


class BagError(FeFusionVprError):
    """A bag, topic or message in a bag is missing or not what was expected."""


RECOVERABLE_ERRORS: tuple[type[Exception], ...] = (FeFusionVprError, MessageAdapterError)
