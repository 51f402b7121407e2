"""The error and the warning of the training subpackage."""

from __future__ import annotations

from fe_fusion_vpr_ros.errors import FeFusionVprError

__all__ = ['TrainingError', 'TrainingStalledWarning']


class TrainingError(FeFusionVprError):
    """Training data, settings or a training state cannot be used (the message says why)."""


class TrainingStalledWarning(UserWarning):
    """Validation recall has not moved from the untrained start: the settings may not suit the run."""
