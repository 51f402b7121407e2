"""Benchmark: the demo's Recall@1 on each inference path, same checkpoints, same bags.

Runs after ``fe-fusion-vpr demo --out DIR`` (or ``./scripts/demo.sh``): takes the untrained
and trained checkpoints and the simulated bags the demo left in ``DIR`` and, for each path
of ``--paths``, maps the held-out daytime drive and queries it with the held-out sunset
and night drives exactly as the demo's step 4 does (its own functions). Only the
inference path changes between rows, so differences are the path's. Prints a Markdown
table with the command; ``--output`` also writes it to a file.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

from _common import command_line, write_results

from fe_fusion_vpr_ros.demo import demo
from fe_fusion_vpr_ros.network import DescriptorExtractor


def finished_demo(demo_output: Path, seed: int) -> tuple[dict, argparse.Namespace, dict[tuple[str, str], Path]]:
    """A finished demo run's results.json, the arguments it ran with, and its bags (reused, not simulated again)."""
    summary = json.loads((demo_output / 'results.json').read_text())
    demo_args = demo._parser().parse_args(['--out', str(demo_output), '--seed', str(seed),
                                           '--route-length', str(summary['route_length_m']),
                                           '--spacing', str(summary['spacing_m']), '--radius', str(summary['radius_m']),
                                           '--model', summary['network']])
    return summary, demo_args, demo.simulate_drives(demo_output / 'bags', demo_args)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('demo_output', type=Path, help='the --out directory of a finished demo run')
    parser.add_argument('--paths', default='bf16_frozen,openvino_bf16', help='inference paths, comma-separated')
    parser.add_argument('--seed', type=int, default=7, help='world seed of the demo run (--seed of the demo)')
    parser.add_argument('--output', type=Path, default=None, help='also write the table here')
    args = parser.parse_args(argv)
    command = command_line(__file__, argv)
    summary, demo_args, bags = finished_demo(args.demo_output, args.seed)
    lines = ['| network | path | query | queries | R@1 | R@5 | R@10 | F1-max | seconds |',
             '|---|---|---|---:|---:|---:|---:|---:|---:|']
    with tempfile.TemporaryDirectory(prefix='bench_demo_paths-') as scratch:
        for network, checkpoint in summary['checkpoints'].items():
            for name in args.paths.split(','):
                started = time.perf_counter()
                extractor = DescriptorExtractor.from_checkpoint(checkpoint, optimization=name)
                report, _, _ = demo.evaluate_held_out(network, extractor, bags, demo_args,
                                                      Path(scratch) / f'{network}-{name}')
                seconds = time.perf_counter() - started
                for condition, metrics in report[network].items():
                    lines.append(f'| {network} | {name} | {condition} | {metrics["queries"]} | '
                                 f'{metrics["recall@1"]:.3f} | {metrics["recall@5"]:.3f} | '
                                 f'{metrics["recall@10"]:.3f} | {metrics["f1_max"]:.3f} | {seconds:.0f} |')
    text = '\n'.join([f'Command: `{command}` (demo results: {summary.get("optimization", "auto")} path, '
                      f'{summary["map_places"]} map places)', '', *lines]) + '\n'
    write_results(args.output, text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
