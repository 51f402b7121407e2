"""Input normalization against generalisation: each frame/event mode on seen and unseen worlds, beside SAD.

The network's encoders are random on a CPU budget (only NetVLAD and DRW-Net train), so
whatever illumination invariance it has must come from its input. For each normalization
variant this builds the demo's untrained network (the same random weights: ``--seed``) with
that normalization, fits its NetVLAD centroids by k-means on the demo's training daytime
drive under that normalization (as the demo does), and evaluates, on the very keyframes the
SAD baseline gets:

- the demo world's held-out drives (places and conditions seen by the k-means data's world),
- another world (``--unseen-world-seed``): new places, the demo's conditions (sunset, night)
  and one condition the demo never uses (sunrise).

Each: daytime map, one place per 4 m, correct within 10 m, Recall@1 of single keyframes and
of sequences of 10 (the node's default). The drives are simulated once into ``DATA``.

Example (what produced the committed results)::

    .venv/bin/python bench/bench_normalization.py /work/data
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from _common import command_line, cpu_model, isa_flags, machine_header, write_results

from fe_fusion_vpr_ros.demo import demo
from fe_fusion_vpr_ros.evaluation import compare_matchers, descriptor_differences
from fe_fusion_vpr_ros.matching import sad_differences
from fe_fusion_vpr_ros.network import DEFAULT_MODEL, load_model_config

RESULTS = Path(__file__).resolve().parent / 'results' / 'bench_normalization.md'
#: Variant name -> the normalization settings it changes (see fe_fusion_vpr_ros.network.config).
VARIANTS: dict[str, dict[str, Any]] = {
    'fixed': {'frame_mode': 'fixed', 'event_mode': 'clip'},
    'image': {'frame_mode': 'image', 'event_mode': 'clip'},
    **{f'local_contrast floor {floor:g}': {'frame_mode': 'local_contrast', 'contrast_floor': floor,
                                            'local_sigma_px': 8.0, 'event_mode': 'clip'}
       for floor in (0.1, 0.5, 1.0, 2.0)},
    'local_contrast floor 2 sigma 16': {'frame_mode': 'local_contrast', 'contrast_floor': 2.0,
                                        'local_sigma_px': 16.0, 'event_mode': 'clip'},
    **{f'local_contrast noise floor {floor:g}': {'frame_mode': 'local_contrast', 'contrast_floor': floor,
                                                  'floor_reference': 'noise', 'local_sigma_px': 8.0,
                                                  'event_mode': 'clip'}
       for floor in (1.0, 3.0, 10.0, 30.0)},
    'local_contrast floor 2 + event rate': {'frame_mode': 'local_contrast', 'contrast_floor': 2.0,
                                            'local_sigma_px': 8.0, 'event_mode': 'rate'},
}
SEQUENCE = 10
UNSEEN_QUERIES = demo.UNSEEN_QUERIES


def variant_model(base: str, changes: dict[str, Any]) -> dict[str, Any]:
    """The ``base`` model's config as a dict with the normalization ``changes`` applied."""
    config = load_model_config(base).to_dict()
    config['normalization'] = {**config['normalization'], **changes}
    return config


def evaluate_world(extractor: Any, bags: dict, queries: Sequence[str], spacing: float, radius: float,
                   with_sad: bool) -> dict[tuple[str, str, int], float]:
    """Recall@1 by (query condition, matcher, sequence length) on one world's daytime map."""
    reference = demo.describe_drive(bags[('test', 'daytime')], extractor, spacing, thumbnails=with_sad)
    results = {}
    for condition in queries:
        described = demo.describe_drive(bags[('test', condition)], extractor, spacing, thumbnails=with_sad)
        differences = {'network': descriptor_differences(described.descriptors, reference.descriptors)}
        if with_sad:
            differences['sad'] = sad_differences(described.thumbnails, reference.thumbnails)
        for row in compare_matchers(differences, reference.positions, described.positions, radius_m=radius,
                                    ns=(1,), sequence_lengths=[1, SEQUENCE]):
            results[(condition, row.matcher, row.sequence_length)] = row.evaluation.recall[1]
    return results


#: World label -> (bags by (role, condition), query conditions).
Worlds = dict[str, tuple[dict, Sequence[str]]]


def generalisation_parser(doc: str, variants: Iterable[str], results: Path) -> argparse.ArgumentParser:
    """The options every generalisation benchmark shares: data folder, world seeds, variants, output."""
    parser = argparse.ArgumentParser(description=doc.split('\n\n')[0])
    parser.add_argument('data', type=Path, help='directory for the simulated drives (reused when there)')
    parser.add_argument('--seed', type=int, default=7, help='demo world seed (and the weights seed)')
    parser.add_argument('--unseen-world-seeds', default='11,13',
                        help='world seeds never trained on, comma separated (the last one: kept out of choosing)')
    parser.add_argument('--variants', default=','.join(variants), help='comma-separated names from VARIANTS')
    parser.add_argument('--output', type=Path, default=results, help='results file (Markdown)')
    return parser


def simulate_worlds(args: argparse.Namespace) -> tuple[argparse.Namespace, Worlds]:
    """The demo's settings for ``args.seed`` and its worlds: the demo world's drives, then each unseen world's."""
    demo_args = demo._parser().parse_args(['--seed', str(args.seed)])  # the demo's drives, spacing and radius
    seen = demo.simulate_drives(args.data / 'demo', demo_args)
    worlds: Worlds = {f'world {args.seed} (k-means world, held-out drives)': (seen, demo.QUERIES)}
    for seed in (int(part) for part in args.unseen_world_seeds.split(',')):
        bags = demo.simulate_unseen_world(args.data / f'world{seed}', seed, demo_args)
        worlds[f'world {seed} (unseen places)'] = (bags, UNSEEN_QUERIES)
    return demo_args, worlds


def table_columns(worlds: Worlds) -> list[tuple[str, str]]:
    """(world, condition) of every column, in the worlds' order."""
    return [(world, condition) for world, (_, queries) in worlds.items() for condition in queries]


def evaluate_rows(extractor: Any, worlds: Worlds, demo_args: argparse.Namespace, label: str, *,
                  with_sad: bool) -> list[str]:
    """Markdown rows (single frames, then sequences) of ``extractor`` on every world; SAD's first with ``with_sad``."""
    results = {world: evaluate_world(extractor, bags, queries, demo_args.spacing, demo_args.radius, with_sad)
               for world, (bags, queries) in worlds.items()}
    rows = []
    for matcher in ('sad', 'network') if with_sad else ('network',):
        name = 'SAD baseline' if matcher == 'sad' else label
        for length in (1, SEQUENCE):
            cells = ' | '.join(f'{results[world][(condition, matcher, length)]:.2f}'
                               for world, condition in table_columns(worlds))
            rows.append(f'| {name} | {length} | {cells} |')
    print('\n'.join(rows), flush=True)
    return rows


def results_table(worlds: Worlds, rows: Sequence[str]) -> list[str]:
    """The world list, the header and ``rows``, as Markdown lines."""
    columns = table_columns(worlds)
    names = [f'{world.split(" (")[0]} {condition}' for world, condition in columns]
    return [*[f'- {world}' for world in worlds], '',
            '| matcher | L | ' + ' | '.join(names) + ' |', '|' + ' --- |' * (2 + len(columns)), *rows]


def main(argv: Sequence[str] | None = None) -> int:
    args = generalisation_parser(__doc__, VARIANTS, RESULTS).parse_args(argv)
    started = time.monotonic()
    demo_args, worlds = simulate_worlds(args)
    seen = next(iter(worlds.values()))[0]
    rows: list[str] = []
    with tempfile.TemporaryDirectory(prefix='bench_normalization-') as scratch:
        for number, name in enumerate(args.variants.split(',')):
            demo_args.model = variant_model(DEFAULT_MODEL, VARIANTS[name])
            extractor = demo.untrained_network(seen[('train', 'daytime')], demo_args, Path(scratch) / f'{number}.pt')
            rows += evaluate_rows(extractor, worlds, demo_args, f'untrained, {name}', with_sad=number == 0)
    text = '\n'.join([
        '# Input normalization and generalisation (untrained network, k-means centroids per variant)', '',
        machine_header(cpu_model(), isa_flags(), f'{os.cpu_count()} vCPUs'), '',
        f'Command: `{command_line(__file__, argv)}`', '',
        'Recall@1, daytime map, one place per 4 m, correct within 10 m; L = sequence length. Random weights '
        f'(seed {args.seed}) and k-means centroids from world {args.seed}\'s training daytime drive under each '
        'variant; no triplet training. Conditions: sunset and night are the demo\'s training conditions, sunrise '
        'is in no training set.', '',
        *results_table(worlds, rows), '',
        f'{time.monotonic() - started:.0f} s in all.']) + '\n'
    write_results(args.output, text, keep_notes=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
