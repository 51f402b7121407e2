"""Recognition beside the pixel baseline: FE-Fusion (untrained, trained) and SAD, alone and as sequences.

Runs after ``fe-fusion-vpr demo --out DIR`` (or ``./scripts/demo.sh``): takes the demo's
two checkpoints and its held-out drives (the training world: places and conditions seen in
training, on other drives), and simulates a second world the networks never saw (another
``--unseen-world-seed``, same route length, daytime / sunset / night drives; reused when
already in ``DIR/unseen_world``). On each world the daytime drive is the map and the
sunset and night drives query it, exactly as the demo's step 4 (its own functions, the same
keyframes for every matcher): Recall@1 and recall at 100% precision for sequence lengths
``--lengths`` of each network and of SAD (offline: every place a line end), and the live
pipeline (``run-bag``: the node's :class:`~fe_fusion_vpr_ros.pipeline.LoopClosurePipeline`
with ``sequence_length``, lines ending in its band of single-frame matches) for the trained
network, so the band's cost in recall shows.

Example (what produced the committed results)::

    .venv/bin/python bench/bench_baselines.py demo_output
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from _common import command_line, cpu_model, isa_flags, machine_header, write_results
from bench_demo_paths import finished_demo

from fe_fusion_vpr_ros.database import PlaceDatabase
from fe_fusion_vpr_ros.demo import demo
from fe_fusion_vpr_ros.evaluation import compare_matchers, descriptor_differences, score_rankings
from fe_fusion_vpr_ros.matching import sad_differences
from fe_fusion_vpr_ros.network import DescriptorExtractor
from fe_fusion_vpr_ros.tools import run_bag

RESULTS = Path(__file__).resolve().parent / 'results' / 'bench_baselines.md'
UNSEEN = 'a world never seen in training: new places; conditions seen in training'
SEEN = 'the training world, held-out drives: places and conditions seen in training (other drives)'
CONDITIONS = ('daytime', 'sunset', 'night')


def _live_recall(checkpoint: str, map_dir: Path, query: Path, positions: np.ndarray,
                 places_at: np.ndarray, length: int, demo_args: argparse.Namespace, out: Path) -> tuple[float, float]:
    """Recall@1 and recall at 100% precision of the node's pipeline (run-bag) with ``sequence_length``."""
    parameters = [f'checkpoint:={checkpoint}', 'map_mode:=localize', f'map_path:={map_dir}',
                  'verify:=false', f'sequence_length:={length}', 'exclude_recent_s:=0', 'k:=1',
                  f'min_travel_m:={demo_args.spacing}', 'keyframe_interval_s:=0.000000001']
    run_bag.main([str(query), '--out', str(out), '--position-topic', demo.GROUND_TRUTH.position_topic,
                  *[arg for pair in parameters for arg in ('-p', pair)]])
    records = [json.loads(line) for line in out.read_text().splitlines()]
    if len(records) != len(positions):  # the node's keyframes must be the offline ones
        raise RuntimeError(f'{query}: run-bag gave {len(records)} keyframes, the offline replay {len(positions)}')
    ids = np.array([[r['candidates'][0]['place_id'] if r['candidates'] else -1] for r in records])
    scores = np.array([r['candidates'][0]['similarity'] if r['candidates'] else -1.0 for r in records])
    evaluation = score_rankings(ids, scores, places_at, positions, radius_m=demo_args.radius, ns=(1,))
    return evaluation.recall[1], evaluation.curve.recall_at_full_precision


def measure_world(label: str, exposure: str, bags: dict, checkpoints: dict[str, str], lengths: Sequence[int],
                  demo_args: argparse.Namespace, scratch: Path, live_length: int) -> list[str]:
    """Markdown rows of one world: each matcher by query, R@1 and R@100%P per sequence length."""
    rows: dict[tuple[str, str], dict[int, tuple[float, float]]] = {}
    for network, checkpoint in checkpoints.items():
        extractor = DescriptorExtractor.from_checkpoint(checkpoint, optimization='auto')
        reference = demo.describe_drive(bags[('test', 'daytime')], extractor, demo_args.spacing, thumbnails=True)
        map_dir = scratch / f'{label}-{network}'
        database = PlaceDatabase.create(extractor.descriptor_dim, extractor.fingerprint)
        database.add(reference.descriptors, list(reference.places))
        database.save(map_dir)
        for condition in demo.QUERIES:
            queries = demo.describe_drive(bags[('test', condition)], extractor, demo_args.spacing, thumbnails=True)
            differences = {network: descriptor_differences(queries.descriptors, reference.descriptors)}
            if network == 'untrained':  # the baseline needs no network: once per query
                differences['sad'] = sad_differences(queries.thumbnails, reference.thumbnails)
            for row in compare_matchers(differences, reference.positions, queries.positions, radius_m=demo_args.radius,
                                        ns=(1,), sequence_lengths=lengths):
                curve = row.evaluation.curve
                rows.setdefault((condition, row.matcher), {})[row.sequence_length] = (
                    row.evaluation.recall[1], curve.recall_at_full_precision)
            if network == 'trained':
                rows.setdefault((condition, 'trained, live node (run-bag)'), {})[live_length] = _live_recall(
                    checkpoint, map_dir, bags[('test', condition)], queries.positions, reference.positions,
                    live_length, demo_args, scratch / f'{label}-{condition}.jsonl')
    lines = []
    for (condition, matcher), by_length in sorted(rows.items(), key=lambda item: (item[0][0] != 'sunset', item[0][1])):
        recall = ' | '.join(f'{by_length[n][0]:.2f}' if n in by_length else '' for n in lengths)
        precise = ' | '.join(f'{by_length[n][1]:.2f}' if n in by_length else '' for n in lengths)
        lines.append(f'| {label} | {condition} | {matcher} | {recall} | {precise} |')
    return [f'- {label}: {exposure}', *lines]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('demo_output', type=Path, help='the --out directory of a finished demo run')
    parser.add_argument('--seed', type=int, default=7, help='world seed of the demo run (--seed of the demo)')
    parser.add_argument('--unseen-world-seed', type=int, default=11, help='world seed of the world never trained on')
    parser.add_argument('--lengths', default='1,5,10,20', help='sequence lengths, comma separated')
    parser.add_argument('--live-length', type=int, default=10, help='sequence_length of the live pipeline row')
    parser.add_argument('--output', type=Path, default=RESULTS, help='results file (Markdown)')
    args = parser.parse_args(argv)
    started = time.monotonic()
    lengths = [int(part) for part in args.lengths.split(',')]
    summary, demo_args, bags = finished_demo(args.demo_output, args.seed)
    unseen = demo.simulate_unseen_world(args.demo_output / 'unseen_world', args.unseen_world_seed, demo_args,
                                        conditions=CONDITIONS)
    header = ('| world | query | matcher | ' + ' | '.join(f'R@1 L={n}' for n in lengths) + ' | '
              + ' | '.join(f'R@100%P L={n}' for n in lengths) + ' |')
    with tempfile.TemporaryDirectory(prefix='bench_baselines-') as scratch:
        sections = [*measure_world(f'world {args.seed}', SEEN, bags, summary['checkpoints'], lengths, demo_args,
                                   Path(scratch), args.live_length),
                    *measure_world(f'world {args.unseen_world_seed}', UNSEEN, unseen, summary['checkpoints'],
                                   lengths, demo_args, Path(scratch), args.live_length)]
    notes = [line for line in sections if line.startswith('- ')]
    table = [line for line in sections if line.startswith('|')]
    text = '\n'.join([
        '# Recognition beside the SAD baseline, alone and with sequence matching', '',
        machine_header(cpu_model(), isa_flags(), f'{os.cpu_count()} vCPUs'), '',
        f'Command: `{command_line(__file__, argv)}`', '',
        f'Daytime map, sunset and night queries, one place per {demo_args.spacing:g} m, correct within '
        f'{demo_args.radius:g} m; L = sequence length (1 = single keyframes); the live node row has one entry, at '
        f'L = {args.live_length}. Networks: the demo\'s untrained and trained checkpoints '
        f'({summary.get("training", {}).get("epochs", "?")} epochs, trained on world {args.seed}).', '', *notes, '',
        header, '|' + ' --- |' * (3 + 2 * len(lengths)), *table, '',
        f'{time.monotonic() - started:.0f} s in all.']) + '\n'
    write_results(args.output, text, keep_notes=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
