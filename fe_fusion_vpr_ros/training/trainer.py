"""Training FE-Fusion-VPR end to end with weakly supervised triplets, resumable at any step.

:func:`train` takes a network, a training and a validation :class:`Samples` set, a
:class:`TrainingConfig` and an output directory. Each set holds a *database* traverse
(``config.database_traverse``, by default the set's first traverse) and one or more *query*
traverses; queries are trained (and validated) against the database traverse.

The loop, after NetVLAD's reference training:

1. NetVLAD centroids by k-means on the network's own features
   (:func:`~fe_fusion_vpr_ros.network.initialize_netvlad`), then a validation pass (epoch 0).
2. Each epoch visits the queries in a seeded random order, in blocks of
   ``cache_refresh_queries``: for each block the descriptors of the whole database traverse
   and of the block's queries are recomputed (the mining cache), the block's triplets mined
   (:class:`~fe_fusion_vpr_ros.training.mining.TripletMiner`), then trained in steps of
   ``queries_per_step`` queries with the triplet ranking loss
   (:func:`~fe_fusion_vpr_ros.training.loss.triplet_ranking_loss`).
3. After each epoch: a step of the learning-rate schedule (StepLR), Recall@1/5/10 of the
   validation queries against the validation database
   (:func:`~fe_fusion_vpr_ros.evaluation.recall_at_n`, correct within
   ``recall_radius_m``), ``best.pt`` when Recall@5 improved (or tied and Recall@1 improved:
   :func:`~fe_fusion_vpr_ros.training.report.validation_score`), the training state, a JSON-lines
   log and a loss/recall plot; early stopping after ``patience`` epochs without improvement,
   or after an epoch without a single step: every training query met the margin, so the
   weights, the mining and every later epoch would stay the same (``converged``).
4. At the end PCA-whitening is fitted on the training descriptors of the best weights and
   stored with them in ``model.pt``; Recall@1 with and without it is reported.

``trainable='aggregation'`` trains NetVLAD and DRW-Net only: the encoders (TSFE-Net, MSF-Net)
are frozen in eval mode, so their maps are computed once per run into scratch files and
every step and every mining pass runs on those maps, orders of magnitude cheaper on a CPU.
``trainable='fusion'`` trains one stage deeper, on the same principle: TSFE-Net and MSF-Net
up to S2 (its pooling, conv4_x and attention) are frozen and their S1 and S2 maps cached;
each step runs conv5_x, the lateral fusion, NetVLAD and DRW-Net, which train. Every
BatchNorm keeps the statistics the cached maps and the k-means start were computed with
(eval mode; its scale and shift train), so the start stays the untrained baseline of the run.

Output directory: ``state.pt`` (the training state), ``start.pt``, ``best.pt`` and ``model.pt``
(checkpoints), all of :mod:`~fe_fusion_vpr_ros.training.state`, and ``log.jsonl`` and
``curves.png`` of :mod:`~fe_fusion_vpr_ros.training.report`; every file is written
atomically. The settings are :class:`~fe_fusion_vpr_ros.training.config.TrainingConfig`.

SIGINT and SIGTERM set a flag: the running step finishes, the state is saved and
:func:`train` returns with ``interrupted=True`` (a second signal raises
:class:`KeyboardInterrupt` at once); ``resume=True`` continues exactly where the state left
off, giving the same losses as a run that was never interrupted. When :func:`train` finds
SIGINT ignored, as in a process started under ``nohup`` or with ``cmd &`` in a script, the
process was asked not to stop on Ctrl-C: SIGINT stays ignored and only SIGTERM stops the
run that way. The handlers found at the start are restored at the end.

Under ``torchrun`` (after :func:`~fe_fusion_vpr_ros.training.distributed.init_distributed`)
the same call trains data-parallel: see :mod:`fe_fusion_vpr_ros.training.distributed`. With
``trainable='all'`` each rank's BatchNorm layers see only that rank's share of a step (plain
DDP), so only ``aggregation`` training reproduces the single-process updates.
"""

from __future__ import annotations

import contextlib
import math
import os
import random
import signal
import tempfile
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import faiss
import numpy as np
import torch
from torch import nn
from torch.nn.parallel import DistributedDataParallel

from fe_fusion_vpr_ros.evaluation.metrics import positives_within, recall_at_n
from fe_fusion_vpr_ros.network.clustering import initialize_netvlad
from fe_fusion_vpr_ros.network.model import FEFusionNet
from fe_fusion_vpr_ros.network.pca import PCAWhitening, fit_pca_whitening
from fe_fusion_vpr_ros.training.cache import Samples
from fe_fusion_vpr_ros.training.config import STALL_EPOCHS, TrainingConfig
from fe_fusion_vpr_ros.training.distributed import DistributedContext, current_context
from fe_fusion_vpr_ros.training.errors import NotTrainedWarning, TrainingError, TrainingStalledWarning
from fe_fusion_vpr_ros.training.loss import triplet_ranking_loss
from fe_fusion_vpr_ros.training.mining import Triplet, TripletMiner, require_positions
from fe_fusion_vpr_ros.training.report import (
    RECALL_NS,
    epoch_entry,
    recall_fields,
    start_entry,
    validation_score,
    write_report,
)
from fe_fusion_vpr_ros.training.state import (
    BEST_FILE,
    MODEL_FILE,
    START_FILE,
    Progress,
    Resumable,
    checkpoint_metadata,
    load_best,
    load_state,
    plain_json,
    refuse_existing_state,
    sample_summary,
    save_best,
    save_model,
    save_start,
    save_state,
)

__all__ = ['StepReport', 'TrainingResult', 'train']


@dataclass(frozen=True)
class StepReport:
    """What one optimization step did (passed to ``on_step``)."""

    epoch: int
    step: int  # 1-based, counted over the whole run
    loss: float
    queries: int
    triplets: int  # (query, negative) pairs in the loss


@dataclass(frozen=True)
class TrainingResult:
    """Where a run ended and what it reached."""

    output_dir: Path
    checkpoint: Path | None  # model.pt: best weights + PCA; None when interrupted
    best_checkpoint: Path
    start_checkpoint: Path  # start.pt: the k-means start (epoch 0), the untrained baseline
    epochs: int  # completed epochs
    steps: int
    best_epoch: int
    recall: dict[int, float]  # validation Recall@N of the best weights
    recall_pca: dict[int, float] | None  # the same with PCA-whitening (None without PCA)
    pca_dim: int  # of the PCA-whitening in model.pt; 0 when none was kept
    pca_note: str  # what became of the PCA-whitening, and why
    interrupted: bool
    stopped_early: bool
    history: tuple[dict[str, Any], ...]
    #: Training queries without a database sample within ``positive_radius_m``: skipped every epoch.
    queries_without_positive: int = 0
    query_samples: int = 0  # training queries in all
    #: The last epoch took no step (every training query met the margin): nothing was left to learn.
    converged: bool = False


def train(model: FEFusionNet, train_set: Samples, validation_set: Samples, config: TrainingConfig,
          output_dir: str | os.PathLike[str], *, resume: bool = False, data: Mapping[str, Any] | None = None,
          device: str | torch.device | None = None, channels_last: bool | None = None,
          on_step: Callable[[StepReport], None] | None = None) -> TrainingResult:
    """Train ``model`` in place (see the module docstring); returns where the run ended.

    ``data`` describes the training data for the checkpoints' metadata (bag names, traverse
    counts...; plain JSON). ``resume`` continues from ``output_dir/state.pt`` (the model,
    sets and config must be those of the interrupted run; ``epochs`` and ``patience`` may
    change); without it the directory must not hold a training state. A fresh run seeds
    Python's ``random`` and torch's global RNG with ``config.seed``; with
    ``trainable='aggregation'`` or ``'fusion'`` the frozen parts' parameters are left with ``requires_grad`` off.
    A signal ends the call with ``interrupted=True`` (the caller chooses the exit status).
    ``channels_last`` keeps the weights and the batches in the NHWC layout. None: on a CUDA
    device (its tensor-core convolutions run on it without transposing) and for
    ``trainable='all'`` on a CPU too (its fastest whole-network step on both CPU kinds measured,
    ``bench/results/bench_training*.md``); the cached-head paths keep NCHW on a CPU. It changes
    how the arithmetic is ordered, not what is computed (in float64 the two agree to 1e-12).
    """
    context = current_context()
    with tempfile.TemporaryDirectory(prefix='.scratch-', dir=_output_dir(output_dir)) as scratch:
        run = _Run(model, train_set, validation_set, config, Path(output_dir), data, context,
                   context.device(device), Path(scratch), channels_last)
        with _stop_flag() as stop_requested:
            return run.execute(resume, stop_requested, on_step)


class _Run:
    """One training run: the sets split into database and queries, the miner and the optimizer."""

    def __init__(self, model: FEFusionNet, train_set: Samples, validation_set: Samples, config: TrainingConfig,
                 output: Path, data: Mapping[str, Any] | None, context: DistributedContext, device: torch.device,
                 scratch: Path, channels_last: bool | None = None) -> None:
        if channels_last is None:
            channels_last = device.type == 'cuda' or config.trainable == 'all'
        self.memory_format = torch.channels_last if channels_last else torch.contiguous_format
        self.model = model.to(device, memory_format=self.memory_format)
        self.dist = context
        self.config = config
        self.output = output
        self.device = device
        self.data = plain_json(dict(data or {}), 'data')
        self.sets = {'train': train_set, 'validation': validation_set}
        for name, samples in self.sets.items():
            expected = (model.config.input.height, model.config.input.width)
            if samples.input_size != expected:
                msg = f'{name} samples are {samples.input_size} but the model input size is {expected}'
                raise TrainingError(msg)
        self.split = {name: _split(samples, config.database_traverse, name) for name, samples in self.sets.items()}
        train_db, train_queries = self.split['train']
        try:
            self.miner = TripletMiner(
                require_positions(train_set.positions[train_db], 'training database'),
                require_positions(train_set.positions[train_queries], 'training query'),
                positive_radius=config.positive_radius_m, negative_radius=config.negative_radius_m,
                candidates=config.candidate_negatives, negatives=config.negatives_per_query, margin=config.margin)
        except TrainingError as err:
            msg = f'training set: {err}'
            raise TrainingError(msg) from err
        val_db, val_queries = self.split['validation']
        self.val_positives = positives_within(
            require_positions(validation_set.positions[val_db], 'validation database'),
            require_positions(validation_set.positions[val_queries], 'validation query'), config.recall_radius_m)
        if not any(p.size for p in self.val_positives):
            msg = (f'validation set: no query lies within {config.recall_radius_m} m of the database traverse; '
                   'recall is undefined')
            raise TrainingError(msg)
        for part in _frozen_parts(model, config.trainable):
            part.requires_grad_(False)
        parameters = [p for p in model.parameters() if p.requires_grad]
        if config.optimizer == 'adam':
            self.optimizer: torch.optim.Optimizer = torch.optim.Adam(parameters, lr=config.lr,
                                                                     weight_decay=config.weight_decay)
        else:
            self.optimizer = torch.optim.SGD(parameters, lr=config.lr, momentum=config.momentum,
                                             weight_decay=config.weight_decay)
        self.scheduler = torch.optim.lr_scheduler.StepLR(self.optimizer, config.lr_step_epochs, config.lr_gamma)
        # What a training step runs: the network, or the head on its cached maps; wrapped for
        # gradient averaging when there are several ranks.
        self.head = None if config.trainable == 'all' else _CachedHead(model, config.trainable)
        self.trainee: nn.Module = model if self.head is None else self.head
        if context.active:
            self.trainee = DistributedDataParallel(
                self.trainee, device_ids=[device.index] if device.type == 'cuda' else None)
        self.rng = np.random.default_rng(config.seed)
        self.resumable = Resumable(config, model, self.optimizer, self.scheduler, self.rng,
                                   {name: samples.content_sha256 for name, samples in self.sets.items()})
        self.samples_summary = sample_summary(self.sets, self.split)
        self.samples_summary['train']['queries_without_positive'] = int(self.miner.without_positive.size)
        self.scratch = scratch
        self.maps: dict[str, list[np.ndarray] | None] = {'train': None, 'validation': None}

    # -- the run -------------------------------------------------------------------------

    def execute(self, resume: bool, signalled: Callable[[], bool],
                on_step: Callable[[StepReport], None] | None) -> TrainingResult:
        def stop_requested() -> bool:
            return self.dist.any(signalled())  # every rank stops after the same step

        if resume:
            progress = load_state(self.output, self.resumable)
        else:
            refuse_existing_state(self.output)
            self.dist.barrier()  # every rank has looked for a state before rank 0 writes one
            progress = self._start()
            self._save_state(progress)
        if self.head is not None:
            self._cache_maps()
        budget, last_epoch_s, started = self.config.time_budget_s, 0.0, time.monotonic()
        while (progress.epoch <= self.config.epochs and progress.stale_epochs < self.config.patience
               and not _converged(progress)):
            # The budget ends the run as normally as the last epoch would (best weights, PCA); one epoch always runs.
            if budget and last_epoch_s and self.dist.any(time.monotonic() - started + last_epoch_s > budget):
                break
            epoch_started = time.monotonic()
            if not self._run_epoch(progress, stop_requested, on_step):
                self._save_state(progress)
                return self._result(progress, interrupted=True)
            self._end_epoch(progress)
            self._save_state(progress)
            last_epoch_s = time.monotonic() - epoch_started
            if stop_requested():
                return self._result(progress, interrupted=True)
        return self._finish(progress)

    def _start(self) -> Progress:
        random.seed(self.config.seed)
        torch.manual_seed(self.config.seed)
        train_set = self.sets['train']
        rows = np.unique(np.linspace(0, len(train_set) - 1, min(self.config.kmeans_images, len(train_set)))
                         .round().astype(np.int64))
        initialize_netvlad(self.model, self._image_batches(train_set, rows), per_image=self.config.kmeans_per_image,
                           seed=self.config.seed)
        self.dist.broadcast_module(self.model)  # k-means on each rank; rank 0's result for all
        progress = Progress()
        if self.head is not None:
            self._cache_maps()
        recalls = self._validate()
        progress.history.append(start_entry(recalls, self.optimizer.param_groups[0]['lr']))
        if self.dist.is_main:
            save_start(self.output, self.model, self._metadata(progress, 0, recalls))
        self._improved(progress, recalls, epoch=0)
        self._write_log(progress)
        return progress

    def _run_epoch(self, progress: Progress, stop_requested: Callable[[], bool],
                   on_step: Callable[[StepReport], None] | None) -> bool:
        """Train the rest of the current epoch; False when stopped by a signal (state not yet saved)."""
        config = self.config
        if progress.order is None:
            # The queries with a potential positive; permuting the array draws as permuting its
            # length would, so a set without such queries trains exactly as before.
            progress.order = self.rng.permutation(self.miner.trainable_queries).tolist()
        blocks = math.ceil(len(progress.order) / config.cache_refresh_queries)
        while progress.block < blocks:
            if stop_requested():
                return False
            if progress.mined is None:
                start = progress.block * config.cache_refresh_queries
                ids = np.asarray(progress.order[start:start + config.cache_refresh_queries], dtype=np.int64)
                database_rows, query_rows = self.split['train']
                query_descriptors = self._describe('train', query_rows[ids])
                database_descriptors = self._describe('train', database_rows)
                mined = self.miner.mine(ids, query_descriptors, database_descriptors, self.rng)
                progress.mined, progress.next = list(mined.triplets), 0
                progress.skipped += mined.skipped
            while progress.next < len(progress.mined):
                if stop_requested():
                    return False
                batch = progress.mined[progress.next:progress.next + config.queries_per_step]
                started = time.perf_counter()
                loss = self._step(batch)
                progress.train_seconds += time.perf_counter() - started
                triplets = sum(len(t.negatives) for t in batch)
                progress.next += len(batch)
                progress.step += 1
                progress.steps_in_epoch += 1
                progress.loss_sum += loss
                progress.triplets += triplets
                progress.queries += len(batch)
                if on_step is not None:
                    on_step(StepReport(progress.epoch, progress.step, loss, len(batch), triplets))
            progress.block += 1
            progress.mined, progress.next = None, 0
        return True

    def _step(self, batch: list[Triplet]) -> float:
        """One update on ``batch``; returns its loss (the mean over its query-negative pairs)."""
        database_rows, query_rows = self.split['train']
        share = batch[self.dist.rank::self.dist.world_size]  # this rank's queries of the step
        pairs = sum(len(t.negatives) for t in batch)
        self._train_mode(True)
        if share:
            queries = query_rows[[t.query for t in share]]
            positives = database_rows[[t.positive for t in share]]
            negatives = database_rows[[n for t in share for n in t.negatives]]
            owners = torch.tensor([i for i, t in enumerate(share) for _ in t.negatives], device=self.device)
            # One forward pass over queries, positives and negatives, as NetVLAD's reference does
            # (BatchNorm, when trained, sees the whole tuple batch).
            descriptors = self._forward('train', np.concatenate([queries, positives, negatives]), training=True)
            count = len(share)
            loss = triplet_ranking_loss(descriptors[:count], descriptors[count:2 * count], descriptors[2 * count:],
                                        owners, self.config.margin)
            share_pairs = len(owners)
            # DDP averages gradients over ranks: weighting each rank's mean by its share of the
            # pairs makes the update that of the global mean, as in one process.
            objective = loss * (share_pairs * self.dist.world_size / pairs)
            share_sum = float(loss.detach()) * share_pairs
        else:
            # No query for this rank in a short last step: a zero-gradient pass keeps it in step
            # with DDP's gradient all-reduce.
            objective = self._forward('train', query_rows[[batch[0].query]], training=True).sum() * 0.0
            share_sum = 0.0
        self.optimizer.zero_grad(set_to_none=True)
        objective.backward()
        self.optimizer.step()
        return self.dist.sum(share_sum) / pairs

    def _end_epoch(self, progress: Progress) -> None:
        lr = self.optimizer.param_groups[0]['lr']
        self.scheduler.step()
        recalls = self._validate()
        progress.history.append(epoch_entry(
            progress.epoch, progress.step, recalls, lr, loss_sum=progress.loss_sum,
            steps_in_epoch=progress.steps_in_epoch, queries=progress.queries, triplets=progress.triplets,
            skipped=progress.skipped, train_seconds=progress.train_seconds))
        self._improved(progress, recalls, epoch=progress.epoch)
        if progress.epoch == STALL_EPOCHS and progress.best_epoch == 0 and self.dist.is_main:
            start = progress.history[0]['recall@5']
            warnings.warn(f'training: validation Recall@5 is still no better than the k-means start ({start:.3f}) '
                          f'after {STALL_EPOCHS} epochs with {self.config.optimizer} lr {self.config.lr:g} '
                          f'(trainable {self.config.trainable}); the weights may not be learning: see the '
                          'per-trainable defaults in config/training.yaml', TrainingStalledWarning, stacklevel=2)
        progress.epoch += 1
        progress.order, progress.block, progress.mined, progress.next = None, 0, None, 0
        progress.loss_sum, progress.steps_in_epoch, progress.triplets = 0.0, 0, 0
        progress.queries, progress.skipped, progress.train_seconds = 0, 0, 0.0
        self._write_log(progress)

    def _improved(self, progress: Progress, recalls: dict[int, float], epoch: int) -> None:
        if validation_score(recalls) > (progress.best_recall5, progress.best_recall1):
            progress.best_recall5, progress.best_recall1 = validation_score(recalls)
            progress.best_epoch, progress.stale_epochs = epoch, 0
            if self.dist.is_main:
                save_best(self.output, self.model, self._metadata(progress, epoch, recalls))
        else:
            progress.stale_epochs += 1

    def _finish(self, progress: Progress) -> TrainingResult:
        self.dist.barrier()  # best.pt is written by rank 0 and read by all
        best = load_best(self.output, self.device)
        self.model.load_state_dict(best.model.state_dict())
        recalls = self._validate()
        pca: PCAWhitening | None = None
        recalls_pca: dict[int, float] | None = None
        train_set = self.sets['train']
        pca_dim = min(self.config.pca_dim, len(train_set) - 1, self.model.descriptor_dim)
        pca_note = 'not fitted (pca_dim 0)'
        if pca_dim > 0:
            pca = fit_pca_whitening(self._describe('train', np.arange(len(train_set))), pca_dim)
            recalls_pca = self._validate(pca)
            # The compact descriptor must not cost recall: keep it only within the tolerance.
            loss = recalls[1] - recalls_pca[1]
            if loss > self.config.pca_max_recall_loss:
                pca_note = (f'fitted to {pca_dim}-d but not kept: validation Recall@1 {recalls_pca[1]:.3f} vs '
                            f'{recalls[1]:.3f} without it (more than {self.config.pca_max_recall_loss:g} lower)')
                pca = None
            else:
                pca_note = f'{pca_dim}-d, validation Recall@1 {recalls_pca[1]:.3f} vs {recalls[1]:.3f} without it'
        metadata = self._metadata(progress, progress.best_epoch, recalls)
        metadata['pca_dim'] = pca_dim if pca is not None else 0
        metadata['pca'] = pca_note
        metadata['validation_pca'] = recall_fields(recalls_pca) if recalls_pca is not None else None
        if self.dist.is_main:
            save_model(self.output, self.model, pca, metadata)
            if not metadata['trained']:
                warnings.warn(f'training: no epoch beat the k-means start (validation Recall@5 '
                              f'{progress.best_recall5:.3f} at epoch 0), so {self.output / MODEL_FILE} holds the '
                              'initial weights and is marked trained: false; the node will warn that its network '
                              'is untrained', NotTrainedWarning, stacklevel=2)
        return self._result(progress, interrupted=False, recalls=recalls, recalls_pca=recalls_pca,
                            pca_dim=pca_dim if pca is not None else 0, pca_note=pca_note)

    def _result(self, progress: Progress, *, interrupted: bool, recalls: dict[int, float] | None = None,
                recalls_pca: dict[int, float] | None = None, pca_dim: int = 0, pca_note: str = '') -> TrainingResult:
        best_entry = next(h for h in progress.history if h['epoch'] == progress.best_epoch)
        return TrainingResult(
            output_dir=self.output, checkpoint=None if interrupted else self.output / MODEL_FILE,
            best_checkpoint=self.output / BEST_FILE, start_checkpoint=self.output / START_FILE,
            epochs=progress.epoch - 1, steps=progress.step,
            best_epoch=progress.best_epoch,
            recall=recalls or {n: best_entry[f'recall@{n}'] for n in RECALL_NS}, recall_pca=recalls_pca,
            pca_dim=pca_dim, pca_note=pca_note, interrupted=interrupted,
            stopped_early=not interrupted and progress.epoch <= self.config.epochs, converged=_converged(progress),
            history=tuple(progress.history), queries_without_positive=int(self.miner.without_positive.size),
            query_samples=self.miner.query_size)

    # -- descriptors ---------------------------------------------------------------------

    def _train_mode(self, training: bool) -> None:
        self.model.train(training)
        if self.head is not None:
            # Frozen encoders keep their BatchNorm statistics: their maps were cached in eval
            # mode; so do the trained MSF-Net stages (trainable: fusion), whose k-means start was.
            self.model.tsfe.eval()
            self.model.msf.eval()

    def _forward(self, set_name: str, rows: np.ndarray, *, training: bool = False) -> torch.Tensor:
        """Descriptors of ``rows``; ``training`` runs the (DDP-wrapped) trainee, else the bare model.

        On a GPU the network runs under bf16 autocast (the tensor cores' format; the loss and
        the optimizer stay in fp32); on a CPU in fp32, where bf16 autocast measured slower
        for training (``bench/results/bench_training.md``).
        """
        with torch.autocast('cuda', dtype=torch.bfloat16, enabled=self.device.type == 'cuda'):
            return self._forward_in_precision(set_name, rows, training=training).float()

    def _forward_in_precision(self, set_name: str, rows: np.ndarray, *, training: bool) -> torch.Tensor:
        maps = self.maps[set_name]
        if maps is None:
            frames, events = self.sets[set_name].inputs(rows)
            network = self.trainee if training else self.model
            return network(self._on_device(frames), self._on_device(events))
        tensors = [self._on_device(torch.from_numpy(np.asarray(m[rows]))) for m in maps]
        return (self.trainee if training else self.head)(*tensors)

    def _on_device(self, batch: torch.Tensor) -> torch.Tensor:
        """``batch`` on the run's device, image batches in the run's memory layout."""
        if batch.dim() != 4:
            return batch.to(self.device)
        return batch.to(self.device, memory_format=self.memory_format)

    @torch.no_grad()
    def _describe(self, set_name: str, rows: np.ndarray) -> np.ndarray:
        """(len(rows), D) float32 descriptors in eval mode, each rank describing its shard."""
        self._train_mode(False)
        size = self.config.descriptor_batch
        mine = rows[self.dist.shard(len(rows))]
        chunks = [self._forward(set_name, mine[i:i + size]).float().cpu().numpy() for i in range(0, len(mine), size)]
        local = np.concatenate(chunks) if chunks else np.zeros((0, self.model.descriptor_dim), np.float32)
        return self.dist.gather_rows(local, len(rows))

    def _image_batches(self, samples: Samples, rows: np.ndarray) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        for i in range(0, len(rows), self.config.descriptor_batch):
            yield samples.inputs(rows[i:i + self.config.descriptor_batch])

    @torch.no_grad()
    def _cache_maps(self) -> None:
        """What the frozen part computes of every sample, once, in scratch memory-mapped files."""
        self.model.eval()
        for name, samples in self.sets.items():
            if self.maps[name] is not None:
                continue
            stores: list[np.ndarray] = []
            for start in range(0, len(samples), self.config.descriptor_batch):
                rows = np.arange(start, min(start + self.config.descriptor_batch, len(samples)))
                frames, events = samples.inputs(rows)
                maps = self.head.cached(self._on_device(frames), self._on_device(events))
                if not stores:
                    stores = [np.memmap(self.scratch / f'{name}-{i}.f32', dtype=np.float32, mode='w+',
                                        shape=(len(samples), *m.shape[1:])) for i, m in enumerate(maps)]
                for store, feature_map in zip(stores, maps, strict=True):
                    store[rows] = feature_map.cpu().numpy()
            self.maps[name] = stores

    def _validate(self, pca: PCAWhitening | None = None) -> dict[int, float]:
        database_rows, query_rows = self.split['validation']
        database = self._describe('validation', database_rows)
        queries = self._describe('validation', query_rows)
        if pca is not None:
            database = pca.apply(torch.from_numpy(database)).numpy()
            queries = pca.apply(torch.from_numpy(queries)).numpy()
        index = faiss.IndexFlatIP(database.shape[1])
        index.add(np.ascontiguousarray(database))
        _, predictions = index.search(np.ascontiguousarray(queries), min(max(RECALL_NS), len(database_rows)))
        return recall_at_n(predictions, self.val_positives, RECALL_NS)

    # -- files ---------------------------------------------------------------------------

    def _metadata(self, progress: Progress, epoch: int, recalls: Mapping[int, float]) -> dict[str, Any]:
        return checkpoint_metadata(self.config, self.data, self.samples_summary, epoch=epoch, steps=progress.step,
                                   recalls=recalls)

    def _save_state(self, progress: Progress) -> None:
        if self.dist.is_main:
            save_state(self.output, self.resumable, progress)

    def _write_log(self, progress: Progress) -> None:
        if self.dist.is_main:
            write_report(self.output, progress.history)


def _converged(progress: Progress) -> bool:
    """Whether the last finished epoch took no optimization step (its history entry added none)."""
    history = progress.history
    return len(history) >= 2 and history[-1]['steps'] == history[-2]['steps']


def _frozen_parts(model: FEFusionNet, trainable: str) -> tuple[nn.Module, ...]:
    """The modules whose parameters ``trainable`` leaves untouched."""
    if trainable == 'aggregation':
        return model.tsfe, model.msf
    if trainable == 'fusion':
        return model.tsfe, *model.msf.early_modules()
    return ()


class _CachedHead(nn.Module):
    """The trained part of a network as a module of the frozen part's cached maps (what DDP wraps).

    ``aggregation``: NetVLAD and DRW-Net on the MSF-Net maps; ``fusion``: conv5_x, the
    lateral fusion, NetVLAD and DRW-Net on S1 and S2.
    """

    def __init__(self, model: FEFusionNet, trainable: str) -> None:
        super().__init__()
        self.model = model
        self.trainable = trainable

    def cached(self, frames: torch.Tensor, events: torch.Tensor) -> list[torch.Tensor] | tuple[torch.Tensor, ...]:
        """What the frozen part computes of a batch: the maps this head takes."""
        if self.trainable == 'fusion':
            return self.model.early_stages(frames, events)
        return self.model.local_features(frames, events)

    def forward(self, *maps: torch.Tensor) -> torch.Tensor:
        if self.trainable == 'fusion':
            return self.model.describe_early_stages(*maps)[0]
        return self.model.aggregate(list(maps))[0]


def _split(samples: Samples, database_traverse: str | None, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Rows of the database traverse and of the query traverses."""
    names = samples.traverse_names()
    database = names[0] if database_traverse is None else database_traverse
    if database not in names:
        msg = f'{name} set: no traverse {database!r}; its traverses are {list(names)}'
        raise TrainingError(msg)
    if len(names) < 2:
        msg = (f'{name} set: only the traverse {database!r}; training and validation need a database traverse '
               'and at least one query traverse')
        raise TrainingError(msg)
    database_rows = samples.indices_of(database)
    query_rows = np.flatnonzero(samples.traverses != database)
    return database_rows, query_rows


@contextlib.contextmanager
def _stop_flag() -> Iterator[Callable[[], bool]]:
    """SIGINT/SIGTERM set a flag (a second one raises KeyboardInterrupt); restored on exit.

    A SIGINT found ignored (nohup, a background job of a script) stays ignored: see the module docstring.
    """
    received: list[int] = []

    def handler(signum: int, _frame: object) -> None:
        if received:
            raise KeyboardInterrupt(f'second signal {signum}: stopping without saving')
        received.append(signum)

    previous: dict[int, Any] = {}
    # Handlers can only be installed from the main thread; elsewhere the caller stops training.
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            if signum == signal.SIGINT and signal.getsignal(signum) is signal.SIG_IGN:
                continue
            previous[signum] = signal.signal(signum, handler)
    try:
        yield lambda: bool(received)
    finally:
        for signum, old in previous.items():
            signal.signal(signum, old)


def _output_dir(path: str | os.PathLike[str]) -> Path:
    output = Path(path)
    output.mkdir(parents=True, exist_ok=True)
    return output
