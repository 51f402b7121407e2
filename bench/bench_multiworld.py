"""Training on more worlds: does a more varied training set teach what one world cannot?

The demo trains on one simulated world (daytime database, sunset and night queries, about
110 training queries); on it the triplet loss runs out of violating negatives within a few
epochs and the epoch a held-out world chooses is the k-means start (``bench_train_*.md``).
This benchmark trains the demo's way (:func:`fe_fusion_vpr_ros.training.train`, triplets
with hard negatives, ``--trainable``, best epoch by a validation world neither trained on
nor evaluated) on two training sets, over seeds:

- ``one world``: the demo world's training drives (world ``--world-seed``);
- ``N worlds``: those and the daytime, sunset and night drives of each ``--extra-world-seeds``
  world. Every world's ground truth starts at the same metric origin; each world is one
  training area (:func:`~fe_fusion_vpr_ros.training.areas.join_areas`, what ``train`` does
  with one ``--train`` per world): the daytime drives together are the database traverse,
  and the worlds lie 10 km apart, so no place of one is a positive or a close negative of
  another's.

Each run is scored on the very same keyframes as its k-means start (epoch 0: random
weights, NetVLAD centroids by k-means on its own training frames) and as the SAD pixel
baseline: the demo world's held-out drives and each ``--unseen-world-seeds`` world
(daytime map; sunset, night and sunrise queries; one place per 4 m; correct within 10 m).

Example (what produced the committed results)::

    nice -n 5 .venv/bin/python bench/bench_multiworld.py /work/data_norm --seeds 0
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from _common import command_line, cpu_model, isa_flags, machine_header, training_device, write_results
from bench_ablation import (
    METRICS,
    NETWORKS,
    run_descriptors,
    sample_thumbnails,
    score_worlds,
    table_cell,
    world_samples,
)

from fe_fusion_vpr_ros.demo import demo
from fe_fusion_vpr_ros.evaluation import descriptor_differences
from fe_fusion_vpr_ros.matching import sad_differences
from fe_fusion_vpr_ros.network import DEFAULT_MODEL, build_model, load_model_config
from fe_fusion_vpr_ros.pipeline import PipelineConfig
from fe_fusion_vpr_ros.recordings import GeoReference
from fe_fusion_vpr_ros.training import Samples, train
from fe_fusion_vpr_ros.training.areas import join_areas
from fe_fusion_vpr_ros.training.config import TRAINABLE
from fe_fusion_vpr_ros.training.recordings import Traverse, traverse_samples

RESULTS = Path(__file__).resolve().parent / 'results' / 'bench_multiworld.md'


def training_set(caches: Path, worlds: Sequence[tuple[int, Mapping[tuple[str, str], Path], str]],
                 spacing_m: float) -> Samples:
    """The daytime / sunset / night drives of ``worlds`` (seed, bags, role): one area each, as ``train`` joins them."""
    areas = []
    for seed, bags, role in worlds:
        traverses = [Traverse(bags[(role, 'daytime')], name='0-daytime'),
                     *(Traverse(bags[(role, condition)], name=f'1-{condition}') for condition in demo.QUERIES)]
        areas.append(traverse_samples(caches / f'world{seed}', traverses, load_model_config(DEFAULT_MODEL),
                                      PipelineConfig.distance_keyframes(spacing_m), demo.GROUND_TRUTH,
                                      GeoReference()))
    return join_areas(areas)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('data', type=Path, help='directory for the simulated drives and caches (reused when there)')
    parser.add_argument('--world-seed', type=int, default=7, help='the demo world: training and held-out drives')
    parser.add_argument('--extra-world-seeds', default='1,2,3', help='more training worlds, comma separated')
    parser.add_argument('--unseen-world-seeds', default='11,13,17,19', help='worlds never trained on')
    parser.add_argument('--validation-world-seed', type=int, default=5, help='the world that chooses the best epoch')
    parser.add_argument('--seeds', default='0,1', help='weight and training seeds, comma separated')
    parser.add_argument('--trainable', default='aggregation', choices=TRAINABLE)
    parser.add_argument('--train-seconds', type=float, default=180.0, help='time budget of each run\'s epochs')
    parser.add_argument('--output', type=Path, default=RESULTS, help='results file (Markdown)')
    args = parser.parse_args(argv)
    started = time.monotonic()
    demo_args = demo._parser().parse_args(['--seed', str(args.world_seed), '--train-seconds', str(args.train_seconds)])
    seen = demo.simulate_drives(args.data / 'demo', demo_args)
    evaluation = {f'w{args.world_seed}': (seen, demo.QUERIES)}
    for seed in (int(part) for part in args.unseen_world_seeds.split(',')):
        evaluation[f'w{seed}'] = (demo.simulate_unseen_world(args.data / f'world{seed}', seed, demo_args),
                                  demo.UNSEEN_QUERIES)
    extra = [(seed, demo.simulate_validation_world(args.data / f'validation_world{seed}', seed, demo_args),
              'validation') for seed in (int(part) for part in args.extra_world_seeds.split(','))]
    validation_bags = demo.simulate_validation_world(args.data / f'validation_world{args.validation_world_seed}',
                                                     args.validation_world_seed, demo_args)
    caches = args.data / 'cache' / 'multiworld'
    corpora = {'one world': [(args.world_seed, seen, 'train')],
               f'{1 + len(extra)} worlds': [(args.world_seed, seen, 'train'), *extra]}
    validation = training_set(caches / 'validation', [(args.validation_world_seed, validation_bags, 'validation')],
                              demo_args.spacing)
    samples = {world: world_samples(args.data / 'cache' / 'frame+event' / world, bags, ('daytime', *queries),
                                    DEFAULT_MODEL, demo_args.spacing)
               for world, (bags, queries) in evaluation.items()}
    columns = [f'{world} {condition}' for world, (_, queries) in evaluation.items() for condition in queries]
    thumbnails = {world: sample_thumbnails(samples[world], bags, demo_args.spacing)
                  for world, (bags, _) in evaluation.items()}
    sad = score_worlds({world: {'sad': sad_differences(rows, rows)} for world, rows in thumbnails.items()}, samples,
                       evaluation, demo_args.radius)['sad']
    runs: dict[str, dict[int, dict]] = {}
    with tempfile.TemporaryDirectory(prefix='bench_multiworld-') as scratch:
        for corpus, worlds in corpora.items():
            train_set = training_set(caches / 'train', worlds, demo_args.spacing)
            for seed in (int(part) for part in args.seeds.split(',')):
                config = demo.training_config(demo_args, seed=seed, trainable=args.trainable)
                run_started = time.monotonic()
                out = Path(scratch) / corpus.replace(' ', '_') / f'seed{seed}'
                result = train(build_model(DEFAULT_MODEL, seed=seed), train_set, validation, config, out)
                descriptors = run_descriptors({'untrained': result.start_checkpoint,
                                               'trained': result.checkpoint or result.best_checkpoint},
                                              samples, demo_args.optimization, same_weights=result.best_epoch == 0)
                scores = score_worlds({world: {network: descriptor_differences(descriptors[network][world],
                                                                               descriptors[network][world])
                                               for network in NETWORKS} for world in evaluation},
                                      samples, evaluation, demo_args.radius)
                runs.setdefault(corpus, {})[seed] = {
                    'scores': scores, 'epochs': result.epochs, 'steps': result.steps, 'best_epoch': result.best_epoch,
                    'converged': result.converged, 'queries': result.query_samples,
                    'validation': {'start': result.history[0]['recall@1'], 'best': result.recall[1]},
                    'seconds': time.monotonic() - run_started}
                print(f'{corpus} seed {seed}: best epoch {result.best_epoch} of {result.epochs}, ' + ', '.join(
                    f'{c} {scores["untrained"][c]["R@1"]:.2f} -> {scores["trained"][c]["R@1"]:.2f}' for c in columns),
                    flush=True)
                write_results(args.output, _report(args, argv, runs, sad, columns, time.monotonic() - started),
                              keep_notes=True)
    return 0


def _report(args: argparse.Namespace, argv: Sequence[str] | None, runs: Mapping[str, Mapping[int, dict]],
            sad: Mapping[str, dict], columns: Sequence[str], elapsed_s: float) -> str:
    lines = ['# Training on more worlds (the demo\'s training, one world against several)', '',
             machine_header(cpu_model(), isa_flags(), f'{os.cpu_count()} vCPUs', training_device()), '',
             f'Command: `{command_line(__file__, argv)}`', '',
             f'Training: `trainable: {args.trainable}` with its default optimizer settings, {args.train_seconds:g} s '
             f'of epochs at most, best epoch by Recall@5 (ties: Recall@1) of world {args.validation_world_seed}\'s '
             'sunset and night drives against its daytime drive (a world neither trained on nor evaluated). '
             f'"one world": world {args.world_seed}\'s training drives; "N worlds": those and the daytime, sunset '
             f'and night drives of worlds {args.extra_world_seeds}. "untrained" is each run\'s own k-means start.',
             '', f'Evaluation: w{args.world_seed}: held-out drives of a training world (places and conditions seen '
             f'in training, on other drives); {", ".join(f"w{s}" for s in args.unseen_world_seeds.split(","))}: '
             'never trained on (new places; sunrise is in no training set). Daytime map, one place per 4 m, '
             'correct within 10 m, single keyframes. Cells: mean over the seeds (min-max).', '']
    for metric in METRICS:
        lines += [f'## {metric}', '', '| training set | network | seeds | ' + ' | '.join(columns) + ' | mean |',
                  '|' + ' --- |' * (4 + len(columns)),
                  '| SAD baseline | - | - | ' + ' | '.join(f'{sad[c][metric]:.2f}' for c in columns)
                  + f' | {np.mean([sad[c][metric] for c in columns]):.2f} |']
        for corpus, by_seed in runs.items():
            for network in NETWORKS:
                cells = [table_cell([run['scores'][network][c][metric] for run in by_seed.values()]) for c in columns]
                mean = table_cell([float(np.mean([run['scores'][network][c][metric] for c in columns]))
                              for run in by_seed.values()])
                lines.append(f'| {corpus} | {network} | {len(by_seed)} | ' + ' | '.join(cells) + f' | {mean} |')
        lines.append('')
    lines += ['## Training runs', '', '| training set | seed | training queries | epochs | steps | converged | '
              'best epoch | validation R@1 start -> best | run s |', '|' + ' --- |' * 9]
    for corpus, by_seed in runs.items():
        for seed, run in by_seed.items():
            lines.append(f'| {corpus} | {seed} | {run["queries"]} | {run["epochs"]} | {run["steps"]} | '
                         f'{run["converged"]} | {run["best_epoch"]} | {run["validation"]["start"]:.2f} -> '
                         f'{run["validation"]["best"]:.2f} | {run["seconds"]:.0f} |')
    return '\n'.join([*lines, '', f'{elapsed_s:.0f} s in all.']) + '\n'


if __name__ == '__main__':
    raise SystemExit(main())
