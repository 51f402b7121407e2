"""The training settings, validated once: :class:`TrainingConfig`.

Every field is a :func:`~fe_fusion_vpr_ros.settings.setting` with its description and, for
numbers, its inclusive ``range``; ``config/training.yaml`` lists them with their defaults.
The checks read the ranges, so each bound is written once, and phrase a failure as what the
setting must be (``training: lr must be a positive number, got 0``): the messages the
``train`` tool has always printed for a bad ``--set``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from fe_fusion_vpr_ros.settings import setting
from fe_fusion_vpr_ros.training.errors import TrainingError

__all__ = ['OPTIMIZERS', 'STALL_EPOCHS', 'TRAINABLE', 'TRAINABLE_DEFAULTS', 'TrainingConfig']

#: Parts of the network that training updates (see :mod:`fe_fusion_vpr_ros.training.trainer`).
TRAINABLE = ('all', 'fusion', 'aggregation')
OPTIMIZERS = ('adam', 'sgd')
#: ``optimizer``, ``lr`` and ``weight_decay`` left unset, by ``trainable``. The aggregation
#: head on frozen maps learns within minutes with Adam 1e-3 (the demo); with the paper-style
#: SGD 1e-4 its loss and validation recall did not move in 380 steps. ``fusion`` also trains
#: convolutions (conv5_x and the lateral branches), whose random weights Adam at a tenth of
#: that rate moves without undoing the k-means start in the first steps. The whole network
#: keeps NetVLAD's reference SGD settings, which suit pretrained encoders.
TRAINABLE_DEFAULTS: dict[str, dict[str, Any]] = {
    'aggregation': {'optimizer': 'adam', 'lr': 1e-3, 'weight_decay': 0.0},
    'fusion': {'optimizer': 'adam', 'lr': 1e-4, 'weight_decay': 0.0},
    'all': {'optimizer': 'sgd', 'lr': 1e-4, 'weight_decay': 1e-3},
}
#: ``train`` warns when validation Recall@5 is no better than the k-means start after this many epochs.
STALL_EPOCHS = 5

# Inclusive bounds; > 0 is "at least the smallest positive float".
_POSITIVE = (math.ulp(0.0), math.inf)
_NON_NEGATIVE = (0.0, math.inf)
_AT_LEAST_ONE = (1, math.inf)
_AT_LEAST_ZERO = (0, math.inf)


@dataclass(frozen=True)
class TrainingConfig:
    """Training settings. Defaults follow NetVLAD's PyTorch reference training and the paper."""

    optimizer: str | None = setting(
        None, f'one of {list(OPTIMIZERS)} (the paper varies them per experiment); None: by trainable')
    lr: float | None = setting(None, 'learning rate; None: by trainable', bounds=_POSITIVE)
    momentum: float = setting(0.9, 'SGD momentum (sgd only)', bounds=_NON_NEGATIVE)
    weight_decay: float | None = setting(None, 'weight decay of the optimizer; None: by trainable',
                                         bounds=_NON_NEGATIVE)
    lr_step_epochs: int = setting(
        5, 'StepLR: multiply the learning rate by lr_gamma every this many epochs', bounds=_AT_LEAST_ONE)
    lr_gamma: float = setting(0.5, 'StepLR: the learning-rate factor', bounds=_POSITIVE)
    epochs: int = setting(30, 'epochs to train at most', bounds=_AT_LEAST_ONE)
    queries_per_step: int = setting(4, 'queries (with their triplets) per optimization step', bounds=_AT_LEAST_ONE)
    negatives_per_query: int = setting(10, 'hard negatives per query ...', bounds=_AT_LEAST_ONE)
    candidate_negatives: int = setting(1000, '... mined from this many candidates', bounds=_AT_LEAST_ONE)
    cache_refresh_queries: int = setting(
        1000, 'descriptors of the mining pool are recomputed every this many queries', bounds=_AT_LEAST_ONE)
    margin: float = setting(0.1, 'triplet ranking loss margin', bounds=_POSITIVE)
    positive_radius_m: float = setting(25.0, 'lambda: potential positives lie within', bounds=_POSITIVE)
    negative_radius_m: float = setting(75.0, 'delta: negatives lie beyond (>= positive_radius_m)', bounds=_POSITIVE)
    recall_radius_m: float = setting(
        75.0, 'validation: a retrieval within this distance is correct', bounds=_POSITIVE)
    patience: int = setting(
        10, 'early stopping: epochs without a better validation Recall@5 (ties: Recall@1) before stopping',
        bounds=_AT_LEAST_ONE)
    seed: int = setting(0, 'seed of every random choice of the run', bounds=_AT_LEAST_ZERO)
    pca_dim: int = setting(
        4096, 'PCA-whitening fitted at the end; 0 = none; capped at (training samples - 1) and the descriptor '
        'length', bounds=_AT_LEAST_ZERO)
    pca_max_recall_loss: float = setting(
        0.01, 'PCA is kept only if validation Recall@1 drops by at most this', bounds=_NON_NEGATIVE)
    trainable: str = setting(
        'all', f'one of {list(TRAINABLE)}: aggregation trains NetVLAD + DRW-Net on frozen, cached MSF-Net maps; '
        'fusion also trains MSF-Net\'s last stage (conv5_x) and lateral fusion, on cached S1/S2 maps')
    database_traverse: str | None = setting(None, 'the database traverse of each set; None: its first traverse')
    descriptor_batch: int = setting(16, 'batch size of the mining, validation and map passes', bounds=_AT_LEAST_ONE)
    kmeans_images: int = setting(
        500, 'images sampled for the NetVLAD k-means initialization', bounds=_AT_LEAST_ONE)
    kmeans_per_image: int = setting(100, 'local features per image and scale for it', bounds=_AT_LEAST_ONE)
    augment_copies: int = setting(
        0, 'photometric and event-augmented copies of every training keyframe, as extra query traverses '
        '(fe_fusion_vpr_ros.training.augment); 0 = none', bounds=_AT_LEAST_ZERO)
    time_budget_s: float = setting(
        0.0, '> 0: start no epoch that would end past this many seconds of epochs (this process)',
        bounds=_NON_NEGATIVE)

    def __post_init__(self) -> None:
        for name, value in TRAINABLE_DEFAULTS.get(self.trainable, {}).items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        if self.optimizer not in OPTIMIZERS or self.trainable not in TRAINABLE:
            msg = (f'training: optimizer must be one of {list(OPTIMIZERS)} and trainable one of '
                   f'{list(TRAINABLE)}, got {self.optimizer!r} and {self.trainable!r}')
            raise TrainingError(msg)
        for item in dataclasses.fields(self):
            if item.metadata.get('range') is not None:
                _check_number(item, getattr(self, item.name))
        if self.negative_radius_m < self.positive_radius_m:
            msg = (f'training: negative_radius_m ({self.negative_radius_m}) must be >= positive_radius_m '
                   f'({self.positive_radius_m})')
            raise TrainingError(msg)
        if self.database_traverse is not None and not isinstance(self.database_traverse, str):
            msg = f'training: database_traverse must be a traverse name or None, got {self.database_traverse!r}'
            raise TrainingError(msg)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (JSON- and ``weights_only``-safe)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainingConfig:
        """Build from a mapping; an unknown key is an error listing the valid ones."""
        valid = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(str(key) for key in data if key not in valid)
        if unknown:
            msg = f'training: unknown setting(s) {unknown}; valid settings: {valid}'
            raise TrainingError(msg)
        return cls(**data)


def _check_number(item: dataclasses.Field[Any], value: Any) -> None:
    """Raise naming the setting unless ``value`` has its field's kind and lies in its range.

    An integer setting takes an ``int``; a float setting any finite ``int`` or ``float``,
    kept as given (``lr: 1`` stays 1 in the checkpoint's config). ``bool`` is neither.
    """
    low, high = item.metadata['range']
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if type(item.default) is int:
        valid, requirement = number and isinstance(value, int), f'an integer >= {low}'
    else:
        valid = number and math.isfinite(value)
        requirement = 'a positive number' if low == _POSITIVE[0] else f'a number >= {low:g}'
    if high != math.inf:
        requirement += f' and <= {high:g}'
    if not valid or not low <= value <= high:
        msg = f'training: {item.name} must be {requirement}, got {value!r}'
        raise TrainingError(msg)
