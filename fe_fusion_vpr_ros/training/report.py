"""What a training run reports: one ``log.jsonl`` line per epoch and the ``curves.png`` plot.

The run's history is a list of plain-JSON entries, one per validation: epoch 0 (the
k-means-initialized network, before any step) has ``epoch``, ``steps``, ``loss`` (``None``),
``recall@1/5/10`` and ``lr``; a trained epoch adds ``queries``, ``triplets``,
``skipped_queries`` (queries none of whose negatives violated the margin),
``train_seconds`` (time in steps only) and ``triplets_per_s``. :func:`write_report`
rewrites both files from the whole history, atomically, so they always describe complete
epochs.
"""

from __future__ import annotations

import io
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from fe_fusion_vpr_ros.atomic import atomic_write_bytes, atomic_write_text

__all__ = ['CURVES_FILE', 'LOG_FILE', 'RECALL_NS', 'epoch_entry', 'plot_curves', 'recall_fields', 'start_entry',
           'validation_score', 'write_report']

#: The N of the validation Recall@N that the log, the checkpoints and the result carry.
RECALL_NS = (1, 5, 10)
LOG_FILE = 'log.jsonl'
CURVES_FILE = 'curves.png'


def recall_fields(recalls: Mapping[int, float]) -> dict[str, float]:
    """``{'recall@1': ..., 'recall@5': ..., 'recall@10': ...}`` of a Recall@N mapping."""
    return {f'recall@{n}': float(recalls[n]) for n in RECALL_NS}


def validation_score(recalls: Mapping[int, float]) -> tuple[float, float]:
    """What ranks the epochs (the best one, early stopping): Recall@5, ties broken by Recall@1.

    Recall@5 is NetVLAD's criterion; on a small validation set it saturates (1.0 already at
    the k-means start on the demo world's own night drive under the local-contrast input),
    and then only Recall@1 still tells the epochs apart. Compare the tuples.
    """
    return float(recalls[5]), float(recalls[1])


def start_entry(recalls: Mapping[int, float], lr: float) -> dict[str, Any]:
    """The history entry of epoch 0: the validation of the network before training."""
    return {'epoch': 0, 'steps': 0, 'loss': None, **recall_fields(recalls), 'lr': lr}


def epoch_entry(epoch: int, steps: int, recalls: Mapping[int, float], lr: float, *, loss_sum: float,
                steps_in_epoch: int, queries: int, triplets: int, skipped: int,
                train_seconds: float) -> dict[str, Any]:
    """The history entry of a trained epoch from its sums; ``lr`` is the epoch's learning rate."""
    return {
        'epoch': epoch, 'steps': steps, 'loss': loss_sum / steps_in_epoch if steps_in_epoch else None,
        **recall_fields(recalls), 'lr': lr, 'queries': queries, 'triplets': triplets,
        'skipped_queries': skipped, 'train_seconds': train_seconds,
        'triplets_per_s': triplets / train_seconds if train_seconds > 0 else None}


def write_report(output: Path, history: Sequence[Mapping[str, Any]]) -> None:
    """``output/log.jsonl`` (one JSON line per entry) and ``output/curves.png``, atomically."""
    atomic_write_text(output / LOG_FILE, ''.join(json.dumps(h) + '\n' for h in history))
    plot_curves(history, output / CURVES_FILE)


def plot_curves(history: Sequence[Mapping[str, Any]], path: Path) -> None:
    """Mean triplet loss and validation Recall@N by epoch, side by side, as a PNG."""
    # A bare Figure renders PNG with the Agg canvas and leaves pyplot's global backend alone.
    from matplotlib.figure import Figure

    figure = Figure(figsize=(9, 3.5), layout='constrained')
    loss_axes, recall_axes = figure.subplots(1, 2)
    trained = [h for h in history if h['loss'] is not None]
    loss_axes.plot([h['epoch'] for h in trained], [h['loss'] for h in trained], marker='o')
    loss_axes.set(xlabel='epoch', ylabel='mean triplet loss', title='training loss')
    for n in RECALL_NS:
        recall_axes.plot([h['epoch'] for h in history], [h[f'recall@{n}'] for h in history], marker='o',
                         label=f'Recall@{n}')
    recall_axes.set(xlabel='epoch', ylabel='recall', title='validation', ylim=(0, 1.02))
    recall_axes.legend()
    buffer = io.BytesIO()
    figure.savefig(buffer, format='png', dpi=100)
    atomic_write_bytes(path, buffer.getvalue())
