"""Per-keyframe cost of live sequence matching at 1k, 10k and 100k places.

For each map size a synthetic route (:mod:`fe_fusion_vpr_ros.testing.synthetic_routes`,
512-d: a checkpoint's PCA-whitened descriptors) goes into the index the node would use
(exact up to 10,000 places, HNSW beyond) and a contiguous revisit of it is fed keyframe by
keyframe, as ``vpr_node`` does: the single-frame top-k search (the baseline, same run),
then :class:`~fe_fusion_vpr_ros.matching.LiveSequenceMatcher` on its top-k (the banded
search: lines end at the top-k or at earlier top-k carried along the slopes) and, for
comparison, the same lines ending at every place (what a full difference row per keyframe
costs). Reports p50 / p95 milliseconds per keyframe, the ratio to the search, the places
scored, and how often the banded top-1 equals the exhaustive one.

Example (what produced the committed results)::

    .venv/bin/python bench/bench_sequence_cost.py --sizes 1000,10000,100000
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from _common import command_line, cpu_model, isa_flags, machine_header, write_results

from fe_fusion_vpr_ros.database import IndexSpec, Place, PlaceDatabase
from fe_fusion_vpr_ros.matching import LiveSequenceMatcher, SequenceSettings
from fe_fusion_vpr_ros.testing.synthetic_routes import synthetic_route

RESULTS = Path(__file__).resolve().parent / 'results' / 'bench_sequence_cost.md'
FINGERPRINT = '5e95e95e95e95e95'


def _database(descriptors: np.ndarray) -> PlaceDatabase:
    spec = IndexSpec('exact') if len(descriptors) <= 10_000 else IndexSpec('hnsw', {'m': 32, 'ef_search': 128})
    database = PlaceDatabase.create(descriptors.shape[1], FINGERPRINT, spec)
    database.add(descriptors, [Place(stamp_ns=i) for i in range(len(descriptors))])
    return database


def _revisit(descriptors: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    start = len(descriptors) // 3
    queries = descriptors[start:start + count] + rng.normal(scale=0.04, size=(count, descriptors.shape[1]))
    return (queries / np.linalg.norm(queries, axis=1, keepdims=True)).astype(np.float32)


def _percentiles(values: list[float]) -> tuple[float, float]:
    return float(np.percentile(values, 50) * 1e3), float(np.percentile(values, 95) * 1e3)


def measure(places: int, args: argparse.Namespace) -> dict[str, float]:
    rng = np.random.default_rng(places)
    route = synthetic_route(places, args.dimension, 1, seed=places)
    database = _database(route.map_descriptors)
    traverses = np.zeros(places, dtype=np.int64)
    mean = route.map_descriptors.mean(axis=0)
    settings = SequenceSettings(length=args.length)
    banded, exhaustive = LiveSequenceMatcher(settings), LiveSequenceMatcher(settings)
    everything = np.arange(places)
    search_s, banded_s, exhaustive_s, scored, agree = [], [], [], [], []
    for index, query in enumerate(_revisit(route.map_descriptors, args.keyframes, rng)):
        started = time.perf_counter()
        top = database.search(query, k=args.k)[0].ids
        search_s.append(time.perf_counter() - started)
        started = time.perf_counter()
        result = banded.match(query, top, vectors=database.descriptors, map_traverses=traverses,
                              mean_descriptor=mean, k=args.k)
        banded_s.append(time.perf_counter() - started)
        scored.append(result.scored_places)
        if places <= args.exhaustive_up_to:
            started = time.perf_counter()
            full = exhaustive.match(query, everything, vectors=database.descriptors, map_traverses=traverses,
                                    mean_descriptor=mean, k=args.k)
            exhaustive_s.append(time.perf_counter() - started)
            if index >= args.length - 1:
                agree.append(full.ids[0] == result.ids[0])
    row = {'places': places, 'index': database.index_spec.kind, 'search': _percentiles(search_s[5:]),
           'banded': _percentiles(banded_s[5:]), 'scored': float(np.median(scored))}
    if exhaustive_s:
        row['exhaustive'] = _percentiles(exhaustive_s[5:])
        row['agree'] = float(np.mean(agree))
    return row


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--sizes', default='1000,10000,100000', help='map sizes, comma separated')
    parser.add_argument('--dimension', type=int, default=512, help='descriptor dimension')
    parser.add_argument('--length', type=int, default=10, help='sequence length')
    parser.add_argument('--k', type=int, default=10, help='single-frame top-k (the candidates of the band)')
    parser.add_argument('--keyframes', type=int, default=60, help='query keyframes per size')
    parser.add_argument('--exhaustive-up-to', type=int, default=100_000,
                        help='also time lines ending at every place up to this map size')
    parser.add_argument('--output', type=Path, default=RESULTS, help='results file (Markdown)')
    args = parser.parse_args(argv)
    rows = [measure(int(size), args) for size in args.sizes.split(',')]
    lines = [f'# Live sequence matching: cost per keyframe (length {args.length}, {args.dimension}-d, '
             f'top-{args.k} band)', '', machine_header(cpu_model(), isa_flags(), f'{os.cpu_count()} vCPUs'), '',
             f'Command: `{command_line(__file__, argv)}`', '',
             '| places | index | search p50 / p95 ms (baseline) | banded p50 / p95 ms | banded / search | '
             'places scored | every place as end p50 / p95 ms | banded top-1 = exhaustive |',
             '| --- | --- | --- | --- | --- | --- | --- | --- |']
    for row in rows:
        exhaustive = (f'{row["exhaustive"][0]:.2f} / {row["exhaustive"][1]:.2f}' if 'exhaustive' in row else
                      'not run')
        agree = f'{row["agree"]:.2f}' if 'agree' in row else '-'
        lines.append(f'| {row["places"]:,} | {row["index"]} | {row["search"][0]:.2f} / {row["search"][1]:.2f} | '
                     f'{row["banded"][0]:.2f} / {row["banded"][1]:.2f} | {row["banded"][0] / row["search"][0]:.2f} | '
                     f'{row["scored"]:.0f} | {exhaustive} | {agree} |')
    write_results(args.output, '\n'.join(lines) + '\n', keep_notes=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
