"""The shipped general checkpoint on simulated worlds it was and was not trained on, beside SAD.

``models/fe_fusion_general.pt`` (its model card: ``models/fe_fusion_general.md``) is trained
by ``scripts/train_general_model.sh`` on the daytime, sunset and night drives of worlds 7, 1,
2 and 3, with world 5 choosing the best epoch. This benchmark scores it, its own k-means
start (``--start``: the run's ``start.pt``, the same random encoders before training) and the
SAD pixel baseline on the very same keyframes of:

- world 7's held-out drives (other traverses of a training world: places and conditions
  seen in training);
- worlds 11, 13, 17 and 19: never trained on, and used for no choice (new places; sunrise
  is a condition of no training drive).

Daytime map, one place per 4 m, single keyframes, correct within 10 m.

Example (what produced the committed results)::

    .venv/bin/python bench/bench_general_model.py /work/data_norm --start general_model/training/start.pt
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from _common import command_line, cpu_model, isa_flags, machine_header, write_results
from bench_ablation import METRICS, run_descriptors, sample_thumbnails, score_worlds, world_samples

from fe_fusion_vpr_ros.demo import demo
from fe_fusion_vpr_ros.evaluation import descriptor_differences
from fe_fusion_vpr_ros.matching import sad_differences
from fe_fusion_vpr_ros.network import DEFAULT_MODEL, LoadedCheckpoint, load_checkpoint

RESULTS = Path(__file__).resolve().parent / 'results' / 'bench_general_model.md'


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('data', type=Path, help='directory for the simulated drives and caches (reused when there)')
    parser.add_argument('--checkpoint', default='fe_fusion_general', help='checkpoint path or shipped name')
    parser.add_argument('--start', type=Path, help='the training run\'s start.pt, scored as "k-means start"')
    parser.add_argument('--seen-world-seed', type=int, default=7, help='a training world: its held-out drives')
    parser.add_argument('--unseen-world-seeds', default='11,13,17,19', help='worlds never trained on')
    parser.add_argument('--output', type=Path, default=RESULTS, help='results file (Markdown)')
    args = parser.parse_args(argv)
    started = time.monotonic()
    demo_args = demo._parser().parse_args(['--seed', str(args.seen_world_seed)])
    evaluation = {f'w{args.seen_world_seed}': (demo.simulate_drives(args.data / 'demo', demo_args), demo.QUERIES)}
    for seed in (int(part) for part in args.unseen_world_seeds.split(',')):
        evaluation[f'w{seed}'] = (demo.simulate_unseen_world(args.data / f'world{seed}', seed, demo_args),
                                  demo.UNSEEN_QUERIES)
    samples = {world: world_samples(args.data / 'cache' / 'frame+event' / world, bags, ('daytime', *queries),
                                    DEFAULT_MODEL, demo_args.spacing)
               for world, (bags, queries) in evaluation.items()}
    thumbnails = {world: sample_thumbnails(samples[world], bags, demo_args.spacing)
                  for world, (bags, _) in evaluation.items()}
    networks = {'general': args.checkpoint} | ({'k-means start': args.start} if args.start else {})
    descriptors = run_descriptors(networks, samples, demo_args.optimization, same_weights=False)
    differences = {world: {'SAD': sad_differences(rows, rows)} | {
        network: descriptor_differences(descriptors[network][world], descriptors[network][world])
        for network in networks} for world, rows in thumbnails.items()}
    scores = score_worlds(differences, samples, evaluation, demo_args.radius)
    loaded = load_checkpoint(args.checkpoint)
    write_results(args.output, _report(args, argv, loaded, scores, evaluation, time.monotonic() - started),
                  keep_notes=True)
    return 0


def _report(args: argparse.Namespace, argv: Sequence[str] | None, loaded: LoadedCheckpoint, scores: dict,
            evaluation: dict, elapsed_s: float) -> str:
    seen = f'w{args.seen_world_seed}'
    columns = [f'{world} {condition}' for world, (_, queries) in evaluation.items() for condition in queries]
    unseen = [column for column in columns if not column.startswith(seen + ' ')]
    size_mb = loaded.path.stat().st_size / 1e6
    lines = ['# The general checkpoint on seen and unseen simulated worlds', '',
             machine_header(cpu_model(), isa_flags(), f'{os.cpu_count()} vCPUs'), '',
             f'Command: `{command_line(__file__, argv)}`', '',
             f'Checkpoint: `{loaded.path.name}` ({size_mb:.1f} MB, fingerprint `{loaded.fingerprint[:16]}...`, '
             f'best epoch {loaded.metadata.get("epoch")}, validation R@1 '
             f'{loaded.metadata.get("validation", {}).get("recall@1", float("nan")):.2f} on world 5).', '',
             f'Columns: {seen}: held-out drives of a training world (places and conditions seen in training); '
             'the others: worlds never trained on and used for no choice (sunrise: a condition of no training '
             'drive). Daytime map, one place per 4 m, correct within 10 m, single keyframes. "unseen mean": the '
             'mean over the unseen columns only.', '']
    for metric in METRICS:
        lines += [f'## {metric}', '', '| network | ' + ' | '.join(columns) + ' | unseen mean |',
                  '|' + ' --- |' * (2 + len(columns))]
        for network, by_column in scores.items():
            lines.append(f'| {network} | ' + ' | '.join(f'{by_column[c][metric]:.2f}' for c in columns)
                         + f' | {np.mean([by_column[c][metric] for c in unseen]):.2f} |')
        lines.append('')
    return '\n'.join([*lines, f'{elapsed_s:.0f} s in all.']) + '\n'


if __name__ == '__main__':
    raise SystemExit(main())
