"""The ablation study of the paper's Table IV, measured: every variant trained alike, over seeds, beside SAD.

Each variant of ``models/`` that Table IV compares (frame only, event only, the three scales
concatenated into one NetVLAD instead of DRW-Net, one scale without attention, the full
network) is trained the demo's way (:func:`fe_fusion_vpr_ros.demo.demo.train_network`:
the training drives of the demo world, triplets with hard negatives, NetVLAD + DRW-Net on
frozen encoders, Adam 1e-3, ``--train-seconds`` of epochs, best epoch by validation
Recall@5) once per seed; the seed draws the network's random weights and the training's
order. Each run is scored twice on the very same keyframes: its k-means start (epoch 0,
``start.pt``: untrained) and its trained weights, on

- the demo world's held-out drives (daytime map; sunset and night queries: places and
  conditions seen in training, on other drives),
- each world never trained on (``--unseen-world-seeds``; daytime map; sunset, night, and
  sunrise, a condition in no training set),

one place per 4 m, correct within 10 m: Recall@1, Recall@5 and recall at 100% precision of
single keyframes, mean and range over the seeds, with the SAD pixel baseline on the same
keyframes. The held-out drives are decoded once into sample caches (the training's own
:func:`~fe_fusion_vpr_ros.training.traverse_samples`, one per input contract, shared by
every variant and seed) and described from there through each checkpoint's inference path;
the SAD thumbnails come from the same keyframes (matched by stamp). The drives are
simulated once into ``DATA`` and reused; so are the finished runs
(``DATA/<output stem>.json``): a benchmark cut short goes on where it stopped.

Example (what produced the committed results)::

    nice -n 10 .venv/bin/python bench/bench_ablation.py /work/data_ablation --train-seconds 60
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from _common import command_line, cpu_model, isa_flags, machine_header, training_device, write_results

from fe_fusion_vpr_ros.atomic import atomic_write_text
from fe_fusion_vpr_ros.demo import demo
from fe_fusion_vpr_ros.evaluation import compare_matchers, descriptor_differences
from fe_fusion_vpr_ros.matching import sad_differences
from fe_fusion_vpr_ros.network import DescriptorExtractor, load_model_config
from fe_fusion_vpr_ros.pipeline import PipelineConfig
from fe_fusion_vpr_ros.recordings import GeoReference, recording_thumbnails
from fe_fusion_vpr_ros.training import Samples, TrainingConfig
from fe_fusion_vpr_ros.training.config import TRAINABLE
from fe_fusion_vpr_ros.training.recordings import Traverse, traverse_samples

RESULTS = Path(__file__).resolve().parent / 'results' / 'bench_ablation.md'
#: Table IV's rows, in the paper's order: the model variants of ``models/``.
VARIANTS = ('single_scale_no_attention', 'frame_only', 'event_only', 'concat_aggregation', 'fe_fusion')
#: The paper's Table IV Recall@1 (%) on Brisbane-Event-VPR, sunset1 as the map: sunset2, daytime, morning, sunrise.
PAPER = {'frame_only': (85.63, 78.38, 76.23, 67.98), 'event_only': (93.16, 63.74, 82.16, 53.90),
         'concat_aggregation': (91.57, 68.51, 75.30, 73.21), 'fe_fusion': (95.64, 93.58, 87.41, 86.15)}
PAPER_PAIRS = ('ss1/ss2', 'ss1/dt', 'ss1/mn', 'ss1/sr')
#: What each ``--trainable`` trains, as the results say it.
TRAINED_PARTS = {
    'aggregation': 'NetVLAD + DRW-Net only (`trainable: aggregation`: on a CPU the frame and event encoders stay '
                   'at their random weights, so this measures what the architecture makes of random features plus '
                   'a trained head; the paper trained the whole network, which a GPU would do here)',
    'fusion': 'MSF-Net\'s last stage (conv5_x) and lateral fusion with NetVLAD + DRW-Net (`trainable: fusion`, '
              'on cached S1/S2 maps; the encoders and conv4_x stay at their random weights)',
    'all': 'the whole network (`trainable: all`)',
}


def _optimizer(trainable: str) -> str:
    config = TrainingConfig(trainable=trainable)
    return f'{config.optimizer} {config.lr:g}'
METRICS = {'R@1': lambda e: e.recall[1], 'R@5': lambda e: e.recall[5],
           'R@100%P': lambda e: e.curve.recall_at_full_precision}
NETWORKS = ('untrained', 'trained')
_BATCH = 8


def world_samples(cache: Path, bags: Mapping[tuple[str, str], Path], conditions: Sequence[str],
                  model: str, spacing_m: float) -> Samples:
    """The ``('test', condition)`` drives' keyframes as one sample set (traverse names: the conditions)."""
    traverses = [Traverse(bags[('test', condition)], name=condition) for condition in conditions]
    return traverse_samples(cache, traverses, load_model_config(model), PipelineConfig.distance_keyframes(spacing_m),
                            demo.GROUND_TRUTH, GeoReference())


def sample_thumbnails(samples: Samples, bags: Mapping[tuple[str, str], Path], spacing_m: float) -> np.ndarray:
    """SAD thumbnails of ``samples``' keyframes, row for row; an error unless the replay keeps the same keyframes."""
    config = PipelineConfig.distance_keyframes(spacing_m)
    rows = []
    for condition in samples.traverse_names():
        by_stamp = recording_thumbnails(bags[('test', condition)], config, demo.GROUND_TRUTH, GeoReference())
        stamps = [int(stamp) for stamp in samples.stamps_ns[samples.indices_of(condition)]]
        if sorted(stamps) != sorted(by_stamp):
            msg = (f'{condition}: the sample cache has {len(stamps)} keyframes, the replay {len(by_stamp)}, '
                   f'{len(set(stamps) ^ set(by_stamp))} stamps differ')
            raise RuntimeError(msg)
        rows += [by_stamp[stamp] for stamp in stamps]
    return np.stack(rows)


@torch.no_grad()
def sample_descriptors(extractor: DescriptorExtractor, samples: Samples) -> np.ndarray:
    """(N, D) descriptors of every sample through ``extractor``'s inference path."""
    chunks = [extractor(*samples.inputs(np.arange(start, min(start + _BATCH, len(samples)))))
              for start in range(0, len(samples), _BATCH)]
    return torch.cat(chunks).numpy()


def run_descriptors(checkpoints: Mapping[str, Path], samples: Mapping[str, Samples], optimization: str, *,
                    same_weights: bool) -> dict[str, dict[str, np.ndarray]]:
    """Descriptors by network and world; ``same_weights``: the trained checkpoint holds the start's weights.

    A run whose best epoch is 0 (no epoch beat the k-means start) writes the start's weights
    into its ``model.pt``, so its trained descriptors are the untrained ones: not computed twice.
    """
    descriptors: dict[str, dict[str, np.ndarray]] = {}
    for network, path in checkpoints.items():
        if same_weights and descriptors:
            descriptors[network] = next(iter(descriptors.values()))
            continue
        extractor = DescriptorExtractor.from_checkpoint(path, optimization=optimization)
        descriptors[network] = {world: sample_descriptors(extractor, world_set) for world, world_set in samples.items()}
    return descriptors


def score_world(differences: Mapping[str, np.ndarray], samples: Samples, condition: str,
                radius_m: float) -> dict[str, dict[str, float]]:
    """Single-keyframe figures by matcher of one query condition against the world's daytime map."""
    places, queries = samples.indices_of('daytime'), samples.indices_of(condition)
    rows = compare_matchers({name: matrix[np.ix_(queries, places)] for name, matrix in differences.items()},
                            samples.positions[places], samples.positions[queries], radius_m=radius_m, ns=(1, 5))
    return {row.matcher: {name: float(metric(row.evaluation)) for name, metric in METRICS.items()} for row in rows}


def score_worlds(differences: Mapping[str, Mapping[str, np.ndarray]], samples: Mapping[str, Samples],
                 worlds: Mapping[str, tuple[Any, Sequence[str]]], radius_m: float) -> dict[str, dict[str, dict]]:
    """Figures by matcher and column (``'<world> <condition>'``) from each world's difference matrices by matcher."""
    scores: dict[str, dict[str, dict]] = {}
    for world, (_, queries) in worlds.items():
        for condition in queries:
            for matcher, figures in score_world(differences[world], samples[world], condition, radius_m).items():
                scores.setdefault(matcher, {})[f'{world} {condition}'] = figures
    return scores


def load_record(path: Path) -> tuple[dict[str, dict], dict[str, dict[int, dict]]]:
    """SAD figures and finished runs (variant -> seed -> run) of an earlier invocation; empty without one.

    The record is rewritten after every run, so a benchmark cut short goes on where it stopped.
    """
    if not path.exists():
        return {}, {}
    saved = json.loads(path.read_text())
    return saved['sad'], {variant: {int(seed): run for seed, run in by_seed.items()}
                          for variant, by_seed in saved['runs'].items()}


def table_cell(values: Sequence[float]) -> str:
    if len(values) == 1:
        return f'{values[0]:.2f}'
    return f'{np.mean(values):.2f} ({min(values):.2f}-{max(values):.2f})'


def _table(metric: str, runs: Mapping[str, Mapping[int, dict]], sad: Mapping[str, dict], columns: Sequence[str],
           variants: Sequence[str]) -> list[str]:
    header = ['| variant | network | seeds | ' + ' | '.join(columns) + ' | mean |', '|' + ' --- |' * (4 + len(columns))]
    lines = ['| SAD baseline | - | - | ' + ' | '.join(f'{sad[c][metric]:.2f}' for c in columns)
             + f' | {np.mean([sad[c][metric] for c in columns]):.2f} |']
    for variant in variants:
        seeds = runs.get(variant, {})
        if not seeds:
            continue
        for network in NETWORKS:
            values = {c: [run['scores'][network][c][metric] for run in seeds.values()] for c in columns}
            means = [float(np.mean([run['scores'][network][c][metric] for c in columns])) for run in seeds.values()]
            cells = ' | '.join(table_cell(values[c]) for c in columns)
            lines.append(f'| {variant} | {network} | {len(seeds)} | {cells} | {table_cell(means)} |')
    return header + lines


def _paper_table(runs: Mapping[str, Mapping[int, dict]], columns: Sequence[str], variants: Sequence[str]) -> list[str]:
    lines = ['| variant | ' + ' | '.join(f'paper {p}' for p in PAPER_PAIRS) + ' | paper mean | ours trained, mean of '
             f'{len(columns)} columns | ours untrained, same |', '|' + ' --- |' * (4 + len(PAPER_PAIRS))]
    for variant in variants:
        paper = PAPER.get(variant)
        cells = [f'{v / 100:.3f}' for v in paper] + [f'{np.mean(paper) / 100:.3f}'] if paper else ['-'] * 5
        ours = []
        for network in ('trained', 'untrained'):
            seeds = runs.get(variant, {}).values()
            ours.append(table_cell([float(np.mean([run['scores'][network][c]['R@1'] for c in columns]))
                                    for run in seeds])
                        if seeds else '-')
        lines.append(f'| {variant} | ' + ' | '.join(cells + ours) + ' |')
    return lines


def _training_table(runs: Mapping[str, Mapping[int, dict]], variants: Sequence[str]) -> list[str]:
    lines = ['| variant | seed | epochs | steps | best epoch | validation R@5 start -> best | train s | run s | '
             'step s per epoch (median) |', '| --- | --- | --- | --- | --- | --- | --- | --- | --- |']
    for variant in variants:
        for seed, run in runs.get(variant, {}).items():
            t = run['training']
            lines.append(f'| {variant} | {seed} | {t["epochs"]} | {t["steps"]} | {t["best_epoch"]} | '
                         f'{t["start_validation_recall"]["5"]:.2f} -> {t["validation_recall"]["5"]:.2f} | '
                         f'{t["seconds"]:.0f} | {t["total_seconds"]:.0f} | '
                         f'{_median_cell(t.get("epoch_step_seconds"))} |')
    return lines


def _median_cell(seconds: Sequence[float] | None) -> str:
    """The median of an epoch-time list as a cell ('-' for runs recorded before it was kept)."""
    return f'{float(np.median(seconds)):.1f}' if seconds else '-'


def _report(args: argparse.Namespace, argv: Sequence[str] | None, runs: Mapping[str, Mapping[int, dict]],
            sad: Mapping[str, dict], columns: Sequence[str], variants: Sequence[str], seeds: Sequence[int],
            elapsed_s: float) -> str:
    done = sum(len(by_seed) for by_seed in runs.values())
    planned = len(variants) * len(seeds)
    status = ('complete' if done == planned else
              f'**partial: {done} of {planned} runs (variant x seed) done; the rest did not run**')
    unseen = ', '.join(f'world {seed}' for seed in _seeds(args.unseen_world_seeds))
    return '\n'.join([
        '# Ablation (Table IV analogue): each variant trained alike on the simulator, over seeds', '',
        machine_header(cpu_model(), isa_flags(), f'{os.cpu_count()} vCPUs', training_device()), '',
        f'Command: `{command_line(__file__, argv)}`', '',
        f'Status: {status}. Seeds {", ".join(map(str, seeds))} (weights and training); '
        f'{elapsed_s:.0f} s of runs in all.', '',
        f'Training set: world {args.world_seed}\'s training drives (daytime database, sunset and night queries; '
        + (f'validation: world {args.validation_world_seed}\'s sunset and night drives against its daytime drive, a '
           'world neither trained on nor evaluated), ' if args.validation_world_seed is not None else
           'validation: another night drive), ') + 'the demo\'s training: ' + TRAINED_PARTS[args.trainable] + ', '
        + ('Adam 1e-3, ' if args.trainable == 'aggregation' else f'{_optimizer(args.trainable)}, ')
        + (f'{args.augment_copies} photometric and event-augmented copies of every training keyframe as extra '
           'queries (`augment_copies`), ' if args.augment_copies else 'no augmentation, ') +
        f'a budget of {args.train_seconds:g} s of epochs per run (on the machine above: {training_device()}), '
        'best epoch by validation Recall@5 (ties: Recall@1). "untrained" is the same run\'s k-means start '
        '(epoch 0: random weights, NetVLAD centroids by k-means on the training frames), so the two rows '
        'differ by the training alone.', '',
        'Evaluation: daytime map, one place per 4 m, correct within 10 m, single keyframes (no sequences).',
        f'- world {args.world_seed} sunset / night: held-out drives of the training world: its places and these '
        'conditions were seen in training (on other drives).',
        f'- {unseen} sunset / night / sunrise: never trained on (new places); sunset and night are '
        'training conditions, sunrise is in no training set.', '',
        'Cells: mean over the seeds (min-max); "mean" is the mean over the columns (its min-max over the seeds). '
        'SAD: the patch-normalised 64 x 48 pixel baseline on the very same keyframes (no seed).', '',
        *[line for metric in METRICS for line in (f'## {metric}', '', *_table(metric, runs, sad, columns, variants),
                                                   '')],
        '## Beside the paper (Recall@1)', '',
        'The paper\'s Table IV (Brisbane-Event-VPR, real DAVIS346 drives over 8 km, sunset1 as the map, 75 m, '
        'the whole network trained) beside this benchmark\'s mean Recall@1 over its columns: different data, '
        'different places, different radius and a head-only training, so only the orderings compare.', '',
        *_paper_table(runs, columns, variants), '',
        '## Training runs', '', *_training_table(runs, variants), '']) + '\n'


def _seeds(text: str) -> list[int]:
    return [int(part) for part in text.split(',')]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('data', type=Path, help='directory for the simulated drives and caches (reused when there)')
    parser.add_argument('--world-seed', type=int, default=7, help='the demo world: training and held-out drives')
    parser.add_argument('--unseen-world-seeds', default='11', help='the worlds never trained on, comma separated')
    parser.add_argument('--validation-world-seed', type=int, default=None,
                        help='a world whose sunset and night drives choose the best epoch, as the demo does '
                             '(default: the training world\'s own validation night drive)')
    parser.add_argument('--seeds', default='0,1,2', help='weight and training seeds, comma separated')
    parser.add_argument('--variants', default=','.join(VARIANTS), help='comma-separated model names from models/')
    parser.add_argument('--train-seconds', type=float, default=60.0, help='time budget of each run\'s epochs')
    parser.add_argument('--augment-copies', type=int, default=0,
                        help='photometric and event-augmented copies of each training keyframe (training.augment)')
    parser.add_argument('--trainable', default='aggregation', choices=TRAINABLE,
                        help='what training updates (TrainingConfig.trainable; its default optimizer settings)')
    parser.add_argument('--output', type=Path, default=RESULTS,
                        help='results file (Markdown); its finished runs are kept in DATA/<its stem>.json')
    args = parser.parse_args(argv)
    variants = args.variants.split(',')
    seeds = _seeds(args.seeds)
    demo_args = demo._parser().parse_args(['--seed', str(args.world_seed), '--train-seconds', str(args.train_seconds)])
    worlds = {f'w{args.world_seed}': (demo.simulate_drives(args.data / 'demo', demo_args), demo.QUERIES)}
    for unseen in _seeds(args.unseen_world_seeds):
        worlds[f'w{unseen}'] = (demo.simulate_unseen_world(args.data / f'world{unseen}', unseen, demo_args),
                                demo.UNSEEN_QUERIES)
    columns = [f'{world} {condition}' for world, (_, queries) in worlds.items() for condition in queries]
    training_bags = worlds[f'w{args.world_seed}'][0]
    validation_world = None
    if args.validation_world_seed is not None:
        validation_world = (args.validation_world_seed, demo.simulate_validation_world(
            args.data / f'validation_world{args.validation_world_seed}', args.validation_world_seed, demo_args))
    record = args.data / f'{args.output.stem}.json'
    sad, runs = load_record(record)
    for seed in seeds:  # seed by seed: a run cut short still has every variant's first seeds
        for variant in variants:
            if seed in runs.get(variant, {}):
                continue  # done by an earlier invocation on the same DATA
            contract = '+'.join(load_model_config(variant).modalities)  # the sample caches' input contract
            caches = args.data / 'cache' / contract
            samples = {world: world_samples(caches / world, bags, ('daytime', *queries), variant, demo_args.spacing)
                       for world, (bags, queries) in worlds.items()}
            demo_args.model = variant
            run_started = time.monotonic()
            run_folder = args.data / 'runs' / args.output.stem / Path(variant).stem / f'seed{seed}'
            checkpoint, start, training = demo.train_network(training_bags, demo_args, run_folder,
                                                             seed=seed, cache=caches / 'training',
                                                             augment_copies=args.augment_copies,
                                                             trainable=args.trainable,
                                                             validation_world=validation_world)
            training['seconds'] = time.monotonic() - run_started
            descriptors = run_descriptors({'untrained': start, 'trained': checkpoint}, samples,
                                          demo_args.optimization, same_weights=training['best_epoch'] == 0)
            differences: dict[str, dict[str, np.ndarray]] = {}
            for world, (bags, queries) in worlds.items():
                differences[world] = {network: descriptor_differences(descriptors[network][world],
                                                                      descriptors[network][world])
                                      for network in NETWORKS}
                if f'{world} {queries[0]}' not in sad:
                    thumbnails = sample_thumbnails(samples[world], bags, demo_args.spacing)
                    differences[world]['sad'] = sad_differences(thumbnails, thumbnails)
            scores = score_worlds(differences, samples, worlds, demo_args.radius)
            sad.update(scores.pop('sad', {}))
            training['total_seconds'] = time.monotonic() - run_started
            runs.setdefault(variant, {})[seed] = {'training': training, 'scores': scores}
            print(f'{variant} seed {seed}: best epoch {training["best_epoch"]}, ' + ', '.join(
                f'{c} R@1 {scores["untrained"][c]["R@1"]:.2f} -> {scores["trained"][c]["R@1"]:.2f}' for c in columns),
                flush=True)
            atomic_write_text(record, json.dumps({'sad': sad, 'runs': runs}, indent=1) + '\n')
            elapsed_s = sum(run['training']['total_seconds'] for by_seed in runs.values() for run in by_seed.values())
            write_results(args.output, _report(args, argv, runs, sad, columns, variants, seeds, elapsed_s),
                          keep_notes=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
