"""Encoder initialization against generalisation: random vs data-dependent, on seen and unseen worlds, beside SAD.

On a CPU budget only NetVLAD and DRW-Net train, so the encoders keep their initial weights.
For each variant this builds the demo's untrained network (the same random weights:
``--seed``; default model and normalization), sets its ResNet convolutions from data
(:func:`fe_fusion_vpr_ros.network.initialize_encoders`) or keeps them random, fits its
NetVLAD centroids by k-means, both on the demo's 24 init keyframes of its training daytime
drive (as the demo's untrained network does), and evaluates it with
``bench_normalization.evaluate_world`` on the very keyframes the SAD baseline gets:

- the demo world's held-out drives (places and conditions of the world the init data came from),
- the unseen worlds (``--unseen-world-seeds``): new places, the demo's conditions (sunset,
  night) and one it never uses (sunrise).

No triplet training. ``--init-resnet34`` (ImageNet weights) is not measured: no weights can
be downloaded here. The results file is rewritten after each variant (marked partial until
the last one), so an interrupted run keeps what it measured.

Example (what produced the committed results)::

    .venv/bin/python bench/bench_encoder_init.py /work/data_init
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from _common import command_line, cpu_model, isa_flags, machine_header, write_results
from bench_normalization import evaluate_rows, generalisation_parser, results_table, simulate_worlds

from fe_fusion_vpr_ros.demo import demo
from fe_fusion_vpr_ros.network import DEFAULT_MODEL

RESULTS = Path(__file__).resolve().parent / 'results' / 'bench_encoder_init.md'
#: Variant name -> keyword arguments of initialize_encoders (None: random encoders); unnamed
#: arguments keep initialize_encoders' defaults (pca, whiten, neutral attention, residual 0.25).
VARIANTS: dict[str, dict[str, Any] | None] = {
    'random': None,
    'data pca': {'method': 'pca'},
    'data pca unwhitened': {'method': 'pca', 'whiten': False},
    'data pca random attention': {'method': 'pca', 'attention': 'random'},
    'data pca residual 0': {'method': 'pca', 'residual_scale': 0.0},
    'data pca residual 1': {'method': 'pca', 'residual_scale': 1.0},
    'data kmeans': {'method': 'kmeans'},
    'data pca backbone': {'method': 'pca', 'scope': 'backbone'},
}
#: What a run measures unless told (the slower and the less telling variants are there on request).
DEFAULT_VARIANTS = ('random', 'data pca', 'data pca unwhitened', 'data pca random attention', 'data kmeans')


def main(argv: Sequence[str] | None = None) -> int:
    parser = generalisation_parser(__doc__, DEFAULT_VARIANTS, RESULTS)
    args = parser.parse_args(argv)
    names = args.variants.split(',')
    unknown = [name for name in names if name not in VARIANTS]
    if unknown:
        parser.error(f'unknown variants {unknown}; valid: {", ".join(VARIANTS)}')
    started = time.monotonic()
    demo_args, worlds = simulate_worlds(args)
    demo_args.model = DEFAULT_MODEL
    bag = next(iter(worlds.values()))[0][('train', 'daytime')]
    rows: list[str] = []
    costs: list[str] = []
    with tempfile.TemporaryDirectory(prefix='bench_encoder_init-') as scratch:
        for number, name in enumerate(names):
            variant_started = time.monotonic()
            extractor = demo.untrained_network(bag, demo_args, Path(scratch) / f'{number}.pt',
                                               encoders=VARIANTS[name])
            init = extractor.metadata['encoder_init']
            rows += evaluate_rows(extractor, worlds, demo_args, f'untrained, {name}', with_sad=number == 0)
            costs.append(_cost_line(name, init, time.monotonic() - variant_started))
            _write(args, argv, worlds, rows, costs, started, done=number + 1 == len(names))
    return 0


def _cost_line(name: str, init: dict[str, Any], seconds: float) -> str:
    if init['encoders'] == 'random':
        return f'- {name}: no encoder init; {seconds:.0f} s wall for init + evaluation'
    return (f'- {name}: method {init["method"]}, scope {init["scope"]}, residual_scale {init["residual_scale"]:g}, '
            f'whiten {init["whiten"]}, attention {init["attention"]}, '
            f'{init["layers"]} convolutions from {init["images"]} images x {init["patches_per_image"]} patches: '
            f'{init["cpu_seconds"]:.1f} CPU s; {seconds:.0f} s wall for init + evaluation')


def _write(args: argparse.Namespace, argv: Sequence[str] | None, worlds: dict, rows: list[str], costs: list[str],
           started: float, *, done: bool) -> None:
    status = [] if done else [f'**Partial**: {len(costs)} of {len(args.variants.split(","))} variants measured '
                              'so far (the run was still going when this was written).', '']
    text = '\n'.join([
        '# Encoder initialization and generalisation (untrained network: random or data-dependent encoders, '
        'k-means centroids)', '',
        machine_header(cpu_model(), isa_flags(), f'{os.cpu_count()} vCPUs'), '',
        f'Command: `{command_line(__file__, argv)}`', '', *status,
        'Recall@1, daytime map, one place per 4 m, correct within 10 m; L = sequence length. Default model and '
        f'normalization; random weights (seed {args.seed}); the data-dependent encoders and the k-means centroids '
        f'both come from the same 24 keyframes of world {args.seed}\'s training daytime drive (daytime only: no '
        'sunset, night or sunrise frame, and no frame of the held-out drives or of the unseen worlds); no triplet '
        'training. Conditions: sunset and night are the demo\'s training conditions, sunrise is in no training set. '
        '`--init-resnet34` (ImageNet weights) is not measured: no weights can be downloaded on this machine.', '',
        *results_table(worlds, rows), '',
        'Cost of each variant (CPU s: process time of `initialize_encoders`, both cores, while the machine ran '
        'other jobs):', '', *costs, '',
        f'{time.monotonic() - started:.0f} s in all.']) + '\n'
    write_results(args.output, text, keep_notes=True)


if __name__ == '__main__':
    raise SystemExit(main())
