"""The files a training run saves and resumes from: ``state.pt``, ``best.pt`` and ``model.pt``.

``state.pt`` is the training state, everything a run needs to continue exactly: the model,
optimizer and scheduler states, the numpy / Python / torch RNG states, the config, the
model config, the SHA-256 of both sample sets and the :class:`Progress` (the epoch's query
order, the mined triplets of the current block and the position in it, history). It holds
plain containers and tensors only (the history as JSON text), read back with
:func:`~fe_fusion_vpr_ros.network.checkpoint.read_torch_file`, so a state can never run
code. :func:`load_state` refuses one of another model config, other samples or other
settings, but for those in :data:`RESUMABLE_CHANGES`, which decide when training stops,
not what a step does.

``start.pt`` (the k-means start, epoch 0), ``best.pt`` (the weights of the best validation
Recall@5) and ``model.pt`` (the best weights with their PCA-whitening) are checkpoints of
:func:`~fe_fusion_vpr_ros.network.save_checkpoint` with :func:`checkpoint_metadata`
(``trained: true`` when the weights come from a trained epoch, ``trained: false`` with
``untrained_reason`` when the best validation was epoch 0's k-means start; the config, the
caller's data description, the samples, steps and validation figures); the weights still as
the run's ``seed`` drew them (the encoders, when only NetVLAD and DRW-Net train) are stored
as that seed (``seeded_from``), so each is about 1 MB instead of 84. Every file is
written atomically; under ``torchrun`` only rank 0 calls the writers.
"""

from __future__ import annotations

import dataclasses
import json
import random
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fe_fusion_vpr_ros.network.checkpoint import (
    LoadedCheckpoint,
    load_checkpoint,
    read_torch_file,
    save_checkpoint,
    write_torch_file,
)
from fe_fusion_vpr_ros.network.model import FEFusionNet
from fe_fusion_vpr_ros.network.pca import PCAWhitening
from fe_fusion_vpr_ros.training.cache import Samples
from fe_fusion_vpr_ros.training.config import TrainingConfig
from fe_fusion_vpr_ros.training.errors import TrainingError
from fe_fusion_vpr_ros.training.mining import Triplet
from fe_fusion_vpr_ros.training.report import recall_fields

__all__ = ['BEST_FILE', 'MODEL_FILE', 'RESUMABLE_CHANGES', 'START_FILE', 'STATE_FILE', 'STATE_FORMAT', 'Progress',
           'Resumable', 'checkpoint_metadata', 'load_best', 'load_state', 'plain_json', 'refuse_existing_state',
           'sample_summary', 'save_best', 'save_model', 'save_start', 'save_state']

STATE_FORMAT = 'fe_fusion_vpr.training_state'
_STATE_VERSION = 1
STATE_FILE = 'state.pt'
BEST_FILE = 'best.pt'
MODEL_FILE = 'model.pt'
#: The k-means start (epoch 0): the untrained baseline that shows what training bought.
START_FILE = 'start.pt'
#: Settings a resumed run may change: they decide when training stops, not what a step does.
RESUMABLE_CHANGES = ('epochs', 'patience')


@dataclass
class Progress:
    """Where the run is: everything the loop needs, besides :class:`Resumable`, to continue exactly."""

    epoch: int = 1  # the epoch being run (1-based); epochs done = epoch - 1
    step: int = 0
    order: list[int] | None = None  # the epoch's query order
    block: int = 0
    mined: list[Triplet] | None = None  # triplets of the current block
    next: int = 0  # first triplet of the next step within ``mined``
    loss_sum: float = 0.0
    steps_in_epoch: int = 0
    triplets: int = 0
    queries: int = 0
    skipped: int = 0
    train_seconds: float = 0.0
    best_epoch: int = 0
    best_recall5: float = -1.0
    best_recall1: float = -1.0  # Recall@1 of the best epoch: breaks ties of Recall@5
    stale_epochs: int = 0
    history: list[dict[str, Any]] = dataclasses.field(default_factory=list)

    def to_state(self) -> dict[str, Any]:
        """Plain containers (``weights_only``-safe)."""
        state = dataclasses.asdict(self)
        state['mined'] = None if self.mined is None else [[t.query, t.positive, list(t.negatives)] for t in self.mined]
        state['history'] = json.dumps(self.history)  # floats and None as text: weights_only-safe
        return state

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> Progress:
        """The inverse of :meth:`to_state`."""
        values = dict(state)
        if values['mined'] is not None:
            values['mined'] = [Triplet(int(q), int(p), tuple(int(n) for n in negs)) for q, p, negs in values['mined']]
        values['history'] = json.loads(values['history'])
        if 'best_recall1' not in values:  # a state written before ties were broken: the best epoch's own
            best = [entry for entry in values['history'] if entry['epoch'] == values['best_epoch']]
            values['best_recall1'] = best[0]['recall@1'] if best else -1.0
        return cls(**values)


@dataclass(frozen=True)
class Resumable:
    """The objects of a run that ``state.pt`` saves and a resume restores in place."""

    config: TrainingConfig
    model: FEFusionNet
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    rng: np.random.Generator
    content_sha256: Mapping[str, str]  # of each sample set, by set name


def refuse_existing_state(output: Path) -> None:
    """A fresh run never overwrites a training state: raise when ``output`` holds one."""
    path = output / STATE_FILE
    if path.exists():
        msg = f'{output}: holds a training state ({path.name}); resume it or use another directory'
        raise TrainingError(msg)


def save_state(output: Path, parts: Resumable, progress: Progress) -> None:
    """Write ``output/state.pt`` atomically (the module docstring lists what it holds)."""
    payload = {
        'format': STATE_FORMAT, 'version': _STATE_VERSION,
        'training_config': parts.config.to_dict(), 'model_config': parts.model.config.to_dict(),
        'content_sha256': dict(parts.content_sha256),
        'model': {k: v.detach().cpu().clone() for k, v in parts.model.state_dict().items()},
        'optimizer': parts.optimizer.state_dict(), 'scheduler': parts.scheduler.state_dict(),
        'rng': {'numpy': json.dumps(parts.rng.bit_generator.state), 'python': json.dumps(random.getstate()),
                'torch': torch.get_rng_state()},
        'progress': progress.to_state(),
    }
    write_torch_file(output / STATE_FILE, payload)


def load_state(output: Path, parts: Resumable) -> Progress:
    """Restore ``parts`` and the global RNGs from ``output/state.pt``; returns the progress.

    Raises :class:`TrainingError` naming the file when there is none, it is unreadable, or
    it was saved with another model config, other samples or other settings than those of
    ``parts`` (but for :data:`RESUMABLE_CHANGES`).
    """
    path = output / STATE_FILE
    if not path.is_file():
        msg = f'{output}: nothing to resume (no {path.name})'
        raise TrainingError(msg)
    payload = read_torch_file(path, what='training state', error=TrainingError)
    if not isinstance(payload, dict) or payload.get('format') != STATE_FORMAT:
        msg = f'{path}: not an FE-Fusion-VPR training state'
        raise TrainingError(msg)
    if payload.get('version') != _STATE_VERSION:
        msg = f'{path}: training state version {payload.get("version")!r}, expected {_STATE_VERSION}'
        raise TrainingError(msg)
    if payload['model_config'] != parts.model.config.to_dict():
        msg = f'{path}: was trained with another model config: {payload["model_config"]}'
        raise TrainingError(msg)
    saved = payload['training_config']
    changed = sorted(k for k, v in parts.config.to_dict().items()
                     if saved.get(k) != v and k not in RESUMABLE_CHANGES)
    if changed:
        msg = (f'{path}: training settings differ from the interrupted run in {changed} '
               f'(only {list(RESUMABLE_CHANGES)} may change on resume)')
        raise TrainingError(msg)
    for name, digest in parts.content_sha256.items():
        if payload['content_sha256'][name] != digest:
            msg = f'{path}: the {name} samples differ from those of the interrupted run'
            raise TrainingError(msg)
    parts.model.load_state_dict(payload['model'])
    parts.optimizer.load_state_dict(payload['optimizer'])
    parts.scheduler.load_state_dict(payload['scheduler'])
    parts.rng.bit_generator.state = json.loads(payload['rng']['numpy'])
    version, internal, gauss = json.loads(payload['rng']['python'])
    random.setstate((version, tuple(internal), gauss))
    torch.set_rng_state(payload['rng']['torch'])
    return Progress.from_state(payload['progress'])


def sample_summary(sets: Mapping[str, Samples],
                   split: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> dict[str, dict[str, Any]]:
    """What the checkpoints say of each set: sizes, traverses, database traverse, SHA-256."""
    summary = {}
    for name, samples in sets.items():
        database_rows, query_rows = split[name]
        summary[name] = {'samples': len(samples), 'traverses': list(samples.traverse_names()),
                         'database_traverse': str(samples.traverses[database_rows[0]]),
                         'database_samples': len(database_rows), 'query_samples': len(query_rows),
                         'content_sha256': samples.content_sha256}
    return summary


def checkpoint_metadata(config: TrainingConfig, data: Mapping[str, Any], samples: Mapping[str, Any], *,
                        epoch: int, steps: int, recalls: Mapping[int, float]) -> dict[str, Any]:
    """The metadata of ``best.pt`` and ``model.pt``: weights of ``epoch``, after ``steps`` steps.

    ``data`` is the caller's plain-JSON description of the data, ``samples`` the
    :func:`sample_summary` of the sets and ``recalls`` the weights' validation Recall@N.
    Epoch 0's weights are the random start with k-means centroids, never improved on by
    training: they are marked ``trained: False`` (with the reason), so the node keeps its
    untrained-network warning and ``evaluate`` does not call them trained.
    """
    trained = epoch > 0
    reason = {} if trained else {'untrained_reason': 'no trained epoch beat the k-means start (best epoch 0): '
                                                     'these are the initial weights with k-means centroids'}
    return {'trained': trained, **reason, 'training_config': config.to_dict(), 'data': data, 'samples': samples,
            'epoch': epoch, 'steps': steps, 'validation': recall_fields(recalls),
            'recall_radius_m': config.recall_radius_m}


def _weight_seed(metadata: Mapping[str, Any]) -> int | None:
    """The run's seed, which drew its starting weights: the untrained ones are stored as it (~1 MB, not 84)."""
    seed = metadata.get('training_config', {}).get('seed')
    return seed if isinstance(seed, int) and not isinstance(seed, bool) else None


def save_best(output: Path, model: FEFusionNet, metadata: Mapping[str, Any]) -> None:
    """Write ``output/best.pt``: the weights of the best validation so far."""
    save_checkpoint(output / BEST_FILE, model, metadata=metadata, seeded_from=_weight_seed(metadata))


def save_start(output: Path, model: FEFusionNet, metadata: Mapping[str, Any]) -> None:
    """Write ``output/start.pt``: the weights training starts from (random, k-means centroids), kept as they are.

    The baseline a comparison needs: the same weights, centroids and k-means data as the
    trained run, so the difference is what training did and nothing else.
    """
    save_checkpoint(output / START_FILE, model, metadata=metadata, seeded_from=_weight_seed(metadata))


def load_best(output: Path, device: torch.device) -> LoadedCheckpoint:
    """Read back ``output/best.pt`` (verified like any checkpoint)."""
    return load_checkpoint(output / BEST_FILE, device=device)


def save_model(output: Path, model: FEFusionNet, pca: PCAWhitening | None, metadata: Mapping[str, Any]) -> None:
    """Write ``output/model.pt``: the run's product, the best weights with their PCA-whitening."""
    save_checkpoint(output / MODEL_FILE, model, pca=pca, metadata=metadata, seeded_from=_weight_seed(metadata))


def plain_json(value: dict[str, Any], what: str) -> dict[str, Any]:
    """``value`` through a JSON round trip (what checkpoint metadata may hold); raise naming ``what``."""
    try:
        return json.loads(json.dumps(value, allow_nan=False))
    except (TypeError, ValueError) as err:
        msg = f'training: {what} must be plain JSON data: {err}'
        raise TrainingError(msg) from err
