"""The error and the warnings of the training subpackage."""

from __future__ import annotations

from fe_fusion_vpr_ros.errors import FeFusionVprError

__all__ = ['NotTrainedWarning', 'TrainingError', 'TrainingStalledWarning']


class TrainingError(FeFusionVprError):
    """Training data, settings or a training state cannot be used (the message says why)."""


class TrainingStalledWarning(UserWarning):
    """Validation recall has not moved from the untrained start: the settings may not suit the run."""


class NotTrainedWarning(UserWarning):
    """A run ended with epoch 0's k-means weights as its best: its checkpoint is marked untrained."""
