"""``fe-fusion-vpr train --train REF QUERY... --validate REF QUERY... --out DIR``: train on your recordings.

The paper's weakly supervised triplet training (:mod:`fe_fusion_vpr_ros.training`): the
first bag of ``--train`` is the database traverse (the first N with ``--train-database-bags
N``: one database of several drives) and the others are queries (likewise ``--validate``, a
held-out drive: a validation query that is also a training bag is refused, a validation
database that is one is warned about). ``--train`` given again adds an area (another town,
another simulated world: its own database and queries, kept apart from the others by
:func:`~fe_fusion_vpr_ros.training.areas.join_areas`, so its positions may be in a frame of
its own). Positions from ``--gps BAG=FILE``
(NMEA 0183 or CSV) or a position topic, a GPS logger's clock offset with ``--gps-offset-s
BAG=SECONDS``. Bags may be DDD20 ``.hdf5`` recordings. Keyframes (one per ``--spacing-m``)
are decoded once into a sample cache under ``DIR/cache``. Settings come from
``config/training.yaml`` (or ``--config``) and ``--set name=value``; all of them, and the
model config, go into the checkpoint ``DIR/model.pt`` (best validation Recall@5,
PCA-whitened). Ctrl-C or SIGTERM saves the state and exits 130 (Ctrl-C not when started
with SIGINT ignored, as under nohup); ``--resume`` continues exactly. Under ``torchrun`` it
trains data-parallel. ``--init-encoders data`` sets the encoder convolutions from the training
frames (:func:`~fe_fusion_vpr_ros.network.initialize_encoders`) before the k-means start;
the checkpoints' ``data.encoder_init`` says how the encoders began (random, resnet34, data;
a resumed run copies it from its ``start.pt``).
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from fe_fusion_vpr_ros.errors import ConfigError
from fe_fusion_vpr_ros.network import (
    DEFAULT_MODEL,
    RANDOM_ENCODERS,
    FEFusionNet,
    build_model,
    initialize_encoders,
    load_checkpoint,
)
from fe_fusion_vpr_ros.pipeline import PipelineConfig
from fe_fusion_vpr_ros.resources import config_dir
from fe_fusion_vpr_ros.tools.recording_args import add_gps_offset_option, add_topic_options, recording_options
from fe_fusion_vpr_ros.training import Samples, TrainingConfig, init_distributed, init_from_resnet34, train
from fe_fusion_vpr_ros.training.areas import join_areas
from fe_fusion_vpr_ros.training.augment import Augmentation
from fe_fusion_vpr_ros.training.recordings import Traverse, shared_reference, traverse_samples
from fe_fusion_vpr_ros.training.state import START_FILE

__all__ = ['main', 'training_config']

_INTERRUPTED = 130  # the shell's code for a run ended by SIGINT
_ENCODER_INIT_IMAGES = 64  # training frames that --init-encoders data samples patches from


def training_config(path: str | Path | None, overrides: Sequence[str]) -> TrainingConfig:
    """Settings from a YAML file (default ``config/training.yaml``) with ``name=value`` overrides."""
    file = Path(path) if path else config_dir() / 'training.yaml'
    try:
        values: dict[str, Any] = yaml.safe_load(file.read_text(encoding='utf-8')) or {}
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError(f'training config {file}: cannot read it ({err})') from err
    if not isinstance(values, dict):
        raise ConfigError(f'training config {file}: expected a mapping of settings')
    for pair in overrides:
        name, separator, text = pair.partition('=')
        if not separator:
            raise ConfigError(f'--set {pair!r}: expected NAME=VALUE')
        values[name] = _number_or_text(yaml.safe_load(text))
    return TrainingConfig.from_dict(values)


def _number_or_text(value: Any) -> Any:
    """YAML 1.1 reads ``1e-6`` (no dot) as text; a user typing it means the number."""
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value


def _gps(pairs: Sequence[str]) -> dict[Path, tuple[str, ...]]:
    files: dict[Path, list[str]] = {}
    for pair in pairs:
        bag, separator, file = pair.rpartition('=')
        if not separator or not bag:
            raise ConfigError(f'--gps {pair!r}: expected BAG=FILE (the GPS file of that bag)')
        files.setdefault(Path(bag).resolve(), []).append(file)
    return {bag: tuple(names) for bag, names in files.items()}


def _traverses(bags: Sequence[Path], gps: dict[Path, tuple[str, ...]], what: str,
               database_bags: int = 1) -> list[Traverse]:
    """The set's traverses: its first ``database_bags`` bags share one name, the database's."""
    if database_bags < 1:
        raise ConfigError(f'{what}: the database needs at least one bag, got {database_bags}')
    if len(bags) < database_bags + 1:
        raise ConfigError(f'{what}: give {database_bags} database bag(s) and at least one query traverse '
                          f'({database_bags + 1} bags or more), got {len(bags)}')
    # Names keep the given order (the set's first traverse, by name, is its database); the
    # database bags share that name, so their samples are one database (the paper's Table I
    # joins two drives), positives and negatives mined from both.
    database_name = '00-' + '+'.join(bag.name for bag in bags[:database_bags])
    return [Traverse(bag, gps.get(bag.resolve(), ()), database_name if index < database_bags
                     else f'{index - database_bags + 1:02d}-{bag.name}') for index, bag in enumerate(bags)]


def _check_held_out(train_bags: Sequence[Path], validation_bags: Sequence[Path]) -> None:
    """Refuse a validation query that is a training bag; warn when the validation database is one.

    A query traverse seen in training makes the validation recall (which picks the best
    epoch) measure memory, not recognition. The database traverse may be shared, as in the
    paper's DDD20 split (rec1501983083 is the database of both), so that only warns.
    """
    trained = {bag.resolve(): bag for bag in train_bags}
    seen = [bag for bag in validation_bags[1:] if bag.resolve() in trained]
    if seen:
        msg = (f'--validate query {", ".join(map(str, seen))} is also in --train: a validation query must be held '
               'out of training (its recall picks the best epoch); give a drive not in --train')
        raise ConfigError(msg)
    if validation_bags[0].resolve() in trained:
        warnings.warn(f'train: the validation database {validation_bags[0]} is a training bag: validation recall '
                      'then queries held-out drives against places seen in training', stacklevel=2)


def _encoders_begun(out: Path, fallback: dict[str, Any]) -> dict[str, Any]:
    """The ``encoder_init`` metadata of the run's ``start.pt`` (``fallback`` when it has none)."""
    start = out / START_FILE
    if not start.is_file():
        return fallback
    return load_checkpoint(start).metadata.get('data', {}).get('encoder_init', fallback)


def _data_encoders(model: FEFusionNet, samples: Samples, settings: TrainingConfig) -> dict[str, Any]:
    """``--init-encoders data``: PCA encoders from up to ``_ENCODER_INIT_IMAGES`` training frames.

    Every rank computes the same weights (deterministic for the seed).
    """
    rows = np.unique(np.linspace(0, len(samples) - 1, min(_ENCODER_INIT_IMAGES, len(samples))).round().astype(int))
    batches = [samples.inputs(rows[i:i + settings.descriptor_batch])
               for i in range(0, len(rows), settings.descriptor_batch)]
    report = initialize_encoders(model, batches, seed=settings.seed)
    print(f'data-dependent encoder init: {len(report.layers)} convolutions from {report.images} training frames '
          f'({report.method}, {report.cpu_seconds:.0f} CPU s)')
    return report.metadata()


def main(argv: Sequence[str] | None = None) -> int:
    """Train; returns 0, 130 when interrupted (state saved), or raises a package error naming the bad input."""
    parser = argparse.ArgumentParser(prog='fe-fusion-vpr train', description=__doc__.split('\n\n')[0])
    parser.add_argument('--train', nargs='+', type=Path, required=True, action='append',
                        help='database bag, then query bags, of one area; given again for each further area '
                             '(areas are kept apart: none is a place of another)')
    parser.add_argument('--train-database-bags', type=int, default=1, metavar='N',
                        help='the first N bags of each --train together form its database (default 1)')
    parser.add_argument('--validate', nargs='+', type=Path, required=True,
                        help='held-out database bag, then query bags')
    parser.add_argument('--out', type=Path, required=True, help='output directory (checkpoints, logs, cache)')
    parser.add_argument('--gps', action='append', default=[], metavar='BAG=FILE', help='GPS file of a bag')
    add_gps_offset_option(parser)
    add_topic_options(parser)
    parser.add_argument('--spacing-m', type=float, default=5.0, help='one sample per this many metres')
    parser.add_argument('--model', default=DEFAULT_MODEL, help='model variant in models/ or a YAML path')
    start = parser.add_mutually_exclusive_group()
    start.add_argument('--init-resnet34', help='torchvision resnet34 state dict for the ResNet stages')
    start.add_argument('--init-encoders', choices=('random', 'data'), default='random',
                       help='encoder convolutions: random (default) or data (PCA filters of the training frames, '
                            'layer by layer; see bench/results/bench_encoder_init.md)')
    parser.add_argument('--config', help='training settings YAML (default: config/training.yaml)')
    parser.add_argument('--set', dest='overrides', action='append', default=[], metavar='NAME=VALUE')
    parser.add_argument('--resume', action='store_true', help='continue the interrupted run in --out')
    args = parser.parse_args(list(argv or []))
    settings = training_config(args.config, args.overrides)
    gps = _gps(args.gps)
    areas = [_traverses(bags, gps, '--train' if len(args.train) == 1 else f'--train (area {number})',
                        args.train_database_bags) for number, bags in enumerate(args.train, start=1)]
    validation = _traverses(args.validate, gps, '--validate')
    train_bags = [bag for bags in args.train for bag in bags]
    _check_held_out(train_bags, args.validate)
    # --gps names each bag's files: given per traverse.
    options = recording_options(args, bags=[*train_bags, *args.validate], gps_files=())
    ingestion = PipelineConfig.distance_keyframes(args.spacing_m)
    model = build_model(args.model, seed=settings.seed)
    encoder_init: dict[str, Any] = dict(RANDOM_ENCODERS)
    if args.init_resnet34:
        report = init_from_resnet34(model, args.init_resnet34)
        print(f'ResNet-34 initialization: {report}')
        encoder_init = {'encoders': 'resnet34', 'file': str(args.init_resnet34), 'loaded': len(report.loaded)}
    context = init_distributed()
    reference = shared_reference([*(t for area in areas for t in area), *validation], options)
    caches = {'validation': validation} | ({'train': areas[0]} if len(areas) == 1 else
                                           {f'train-area{n}': area for n, area in enumerate(areas, start=1)})

    # Augmented copies of the training keyframes only: validation measures the recordings as they are.
    augmentation = {'train': Augmentation(copies=settings.augment_copies, seed=settings.seed), 'validation': None}

    def load_samples() -> dict:
        loaded = {name: traverse_samples(args.out / 'cache' / name, traverses, model.config, ingestion, options,
                                         reference, augmentation=augmentation[name.partition('-')[0]])
                  for name, traverses in caches.items()}
        return {'train': join_areas([loaded[name] for name in caches if name != 'validation'],
                                    shared_frame=reference.frame is not None),
                'validation': loaded['validation']}

    if context.is_main:
        samples = load_samples()  # builds the caches once
    context.barrier()
    if not context.is_main:
        samples = load_samples()  # opens them
    if args.resume:  # the state restores the weights: say how the run began, as its start.pt does
        encoder_init = _encoders_begun(args.out, encoder_init)
    elif args.init_encoders == 'data':
        encoder_init = _data_encoders(model, samples['train'], settings)
    data = {name: {'traverses': [t.name for t in traverses], 'samples': len(samples[name])}
            for name, traverses in (('train', areas[0]), ('validation', validation))}
    if len(areas) > 1:  # the joined names: one database, each query after its area
        data['train'].update(traverses=list(samples['train'].traverse_names()), areas=len(areas))
    data['encoder_init'] = encoder_init
    if settings.augment_copies:
        data['augmentation'] = augmentation['train'].to_dict()
    data['spacing_m'] = args.spacing_m
    data['enu_origin'] = reference.frame.to_dict() if reference.frame else None
    result = train(model, samples['train'], samples['validation'], settings, args.out, resume=args.resume, data=data)
    if context.is_main:
        recall = ', '.join(f'R@{n} {value:.3f}' for n, value in result.recall.items())
        pca = (f', with PCA-whitening to {result.pca_dim}-d: '
               + ', '.join(f'R@{n} {v:.3f}' for n, v in result.recall_pca.items())) if result.recall_pca else ''
        start = ' (the k-means start: the checkpoint is marked trained: false)' if result.best_epoch == 0 else ''
        print(f'{result.epochs} epochs, {result.steps} steps; best epoch {result.best_epoch}{start}: '
              f'validation {recall}{pca}')
        if result.converged:
            print('stopped: in the last epoch every training query met the margin (no step), so no later epoch '
                  'could change the weights; more varied training data is what would teach more')
        if result.queries_without_positive:
            print(f'{result.queries_without_positive} of {result.query_samples} training queries have no database '
                  f'sample within positive_radius_m {settings.positive_radius_m:g} m (a GPS offset or a detour): '
                  'skipped')
        print(f'checkpoint {result.checkpoint or result.best_checkpoint}' + (
            '; interrupted: continue with --resume' if result.interrupted else ''))
    return _INTERRUPTED if result.interrupted else 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
