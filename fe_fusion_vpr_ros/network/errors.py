"""Errors of the network subpackage: bad model configs, inputs and checkpoints.

All derive from :class:`NetworkError`, itself a :class:`FeFusionVprError`, so the node and
the CLI catch them with the package root. :class:`ModelConfigError` is also a
:class:`ConfigError`, so code that handles every configuration error catches it too.
"""

from __future__ import annotations

from fe_fusion_vpr_ros.errors import ConfigError, FeFusionVprError

__all__ = ['CheckpointError', 'ModelConfigError', 'NetworkError']


class NetworkError(FeFusionVprError):
    """The network got an input or a state it cannot work with."""


class ModelConfigError(NetworkError, ConfigError):
    """A model configuration (YAML file, name or dict) is missing or invalid."""


class CheckpointError(NetworkError):
    """A checkpoint file is missing, truncated, not a checkpoint, or does not match."""
