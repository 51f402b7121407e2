"""Place database benchmark: build time, memory per place, query latency and recall@10.

For each map size and descriptor dimension (``--sizes PLACES:DIM,...``) this builds the
exact index (the baseline, same run) and the approximate ones on synthetic route
descriptors with revisits (:mod:`fe_fusion_vpr_ros.testing.synthetic_routes`, shared with
the tests), then measures:

- build time (training + add + metadata rows), saved index bytes per place and the
  resident memory the process grew by per place;
- batch-1 query latency (p50, p95 over repeats after warm-up), as the node queries, with
  and without a 30 s temporal-exclusion window, and the speed-up over exact search;
- recall@10 of each approximate index against the exact top-10 of the same queries.

Writes a Markdown table and the exact command to ``bench/results/bench_database.md``.
Not part of the test suite. Example (what produced the committed results)::

    .venv/bin/python bench/bench_database.py --sizes 10000:32768,10000:512,100000:512,1000000:512
"""

from __future__ import annotations

import argparse
import gc
import os
import platform
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import faiss
import numpy as np
from _common import command_line, cpu_kind, machine_header, write_results

from fe_fusion_vpr_ros.database import IndexSpec, Place, PlaceDatabase, TemporalExclusion
from fe_fusion_vpr_ros.testing.synthetic_routes import synthetic_route

RESULTS = Path(__file__).resolve().parent / 'results' / 'bench_database.md'
FINGERPRINT = 'be0c4000be0c4000'
FRAME_NS = 40_000_000  # 25 Hz frames: place i is stamped i * 40 ms
WINDOW = TemporalExclusion(window_ns=30_000_000_000)


@dataclass(frozen=True)
class Row:
    """One measured configuration."""

    places: int
    dimension: int
    index: str
    search: str
    build_s: float
    bytes_per_place: float
    rss_per_place: float
    p50_ms: float
    p95_ms: float
    p50_excluded_ms: float
    speedup: float
    recall10: float


def _rss_bytes() -> int:
    with open('/proc/self/statm') as stream:
        return int(stream.read().split()[1]) * os.sysconf('SC_PAGE_SIZE')


@dataclass(frozen=True)
class Choices:
    """Which approximate indexes to build and how (command-line flags)."""

    indexes: frozenset[str]
    hnsw_m: int = 32
    ef_construction: int = 80
    ef_search: tuple[int, ...] = (64, 128, 256, 512)


def _candidates(places: int, dimension: int, choices: Choices) -> list[tuple[str, IndexSpec, list[dict[str, int]]]]:
    """Approximate indexes to compare, with the search-time settings to sweep."""
    graph = {'m': choices.hnsw_m, 'ef_construction': choices.ef_construction}
    sweep = [{'ef_search': ef} for ef in choices.ef_search]
    if dimension > 4096:  # full NetVLAD size: also a graph over a PCA projection trained on 2k samples
        candidates = [('hnsw', IndexSpec('hnsw', graph), sweep[:2]),
                      ('hnsw+pca512', IndexSpec('hnsw', {**graph, 'pca_dim': 512}), sweep[:2])]
    else:
        pq = {'nlist': 256 if places <= 20000 else 1024, 'pq_m': dimension // 8, 'nbits': 8}
        candidates = [('hnsw', IndexSpec('hnsw', graph), sweep),
                      ('ivfpq', IndexSpec('ivfpq', pq), [{'nprobe': 16}, {'nprobe': 64}]),
                      ('ivfpq+sq8', IndexSpec('ivfpq', {**pq, 'rerank': 8}), [{'nprobe': 16}, {'nprobe': 64}])]
    return [c for c in candidates if c[0].split('+')[0] in choices.indexes or c[0] in choices.indexes]


def _latencies(database: PlaceDatabase, queries: np.ndarray, stamps: np.ndarray | None,
               repeats: int) -> np.ndarray:
    """Per-query wall times in ms, batch 1, after a warm-up pass over 20 queries."""
    exclusion = None if stamps is None else WINDOW
    for i in range(min(20, len(queries))):
        database.search(queries[i], 10, exclusion=exclusion,
                        query_stamps_ns=None if stamps is None else stamps[i:i + 1])
    times = []
    for _ in range(repeats):
        for i in range(len(queries)):
            start = time.perf_counter()
            database.search(queries[i], 10, exclusion=exclusion,
                            query_stamps_ns=None if stamps is None else stamps[i:i + 1])
            times.append(time.perf_counter() - start)
    return np.array(times) * 1e3


def _build(spec: IndexSpec, descriptors: np.ndarray, places: list[Place],
           training_rows: int) -> tuple[PlaceDatabase, float, int]:
    gc.collect()
    rss_before = _rss_bytes()
    start = time.perf_counter()
    training = descriptors[np.linspace(0, len(descriptors) - 1, training_rows).astype(np.int64)] \
        if spec.min_training else None
    database = PlaceDatabase.create(descriptors.shape[1], FINGERPRINT, spec, training_descriptors=training)
    for first in range(0, len(descriptors), 100_000):  # as an offline tool adds bag by bag
        database.add(descriptors[first:first + 100_000], places[first:first + 100_000])
    return database, time.perf_counter() - start, _rss_bytes() - rss_before


def _saved_index_bytes(database: PlaceDatabase) -> tuple[int, float, float]:
    with tempfile.TemporaryDirectory(dir=os.environ.get('BENCH_TMP')) as scratch:
        start = time.perf_counter()
        version = database.save(Path(scratch) / 'map')
        saved = time.perf_counter() - start
        size = (version / 'index.faiss').stat().st_size
        start = time.perf_counter()
        PlaceDatabase.load(Path(scratch) / 'map', model_fingerprint=FINGERPRINT, dimension=database.dimension)
        return size, saved, time.perf_counter() - start


def _recall(truth: list, found: list) -> float:
    return float(np.mean([len(set(t.ids) & set(f.ids)) / 10 for t, f in zip(truth, found, strict=True)]))


def bench_size(places: int, dimension: int, n_queries: int, repeats: int, choices: Choices,
               log: list[str]) -> list[Row]:
    """Measure every index type on one map size; exact first, as the baseline."""
    print(f'\n== {places} places x {dimension}-d ==', flush=True)
    route = synthetic_route(places, dimension, n_queries, seed=1)
    metadata = [Place(stamp_ns=i * FRAME_NS, sequence='daytime') for i in range(places)]
    query_stamps = (route.query_places * FRAME_NS + 3600 * 10**9).astype(np.int64)  # a later revisit
    rows: list[Row] = []
    exact, build_s, rss = _build(IndexSpec('exact'), route.map_descriptors, metadata, 0)
    size, save_s, load_s = _saved_index_bytes(exact)
    log.append(f'{places}x{dimension} exact: save {save_s:.2f} s, verified load {load_s:.2f} s')
    truth = exact.search(route.query_descriptors, 10)
    latency_queries = min(n_queries, 50 if places * dimension > 2e8 else n_queries)  # exact is slow
    baseline = _latencies(exact, route.query_descriptors[:latency_queries], None, repeats)
    excluded = _latencies(exact, route.query_descriptors[:latency_queries], query_stamps, 1)
    exact_p50 = float(np.median(baseline))
    rows.append(Row(places, dimension, 'exact', '-', build_s, size / places, rss / places, exact_p50,
                    float(np.percentile(baseline, 95)), float(np.median(excluded)), 1.0, 1.0))
    print(rows[-1], flush=True)
    for name, spec, settings in _candidates(places, dimension, choices):
        training_rows = min(places, 2000 if spec.params.get('pca_dim') and dimension > 4096 else 40_000)
        database, build_s, rss = _build(spec, route.map_descriptors, metadata, training_rows)
        size, save_s, load_s = _saved_index_bytes(database)
        log.append(f'{places}x{dimension} {name}: save {save_s:.2f} s, verified load {load_s:.2f} s')
        for setting in settings:
            database.set_search_params(**setting)
            found = database.search(route.query_descriptors, 10)
            latency = _latencies(database, route.query_descriptors, None, repeats)
            excluded = _latencies(database, route.query_descriptors, query_stamps, 1)
            p50 = float(np.median(latency))
            rows.append(Row(places, dimension, name, ','.join(f'{k}={v}' for k, v in setting.items()),
                            build_s, size / places, rss / places, p50, float(np.percentile(latency, 95)),
                            float(np.median(excluded)), exact_p50 / p50, _recall(truth, found)))
            print(rows[-1], flush=True)
        del database
    del exact
    return rows


def _markdown(rows: Sequence[Row], log: Sequence[str], command: str, wall_s: float) -> str:
    lines = [
        '# bench_database: place database build, memory, latency, recall@10', '',
        f'Command: `{command}`', '',
        machine_header(cpu_kind(), f'{os.cpu_count()} CPUs (shared with other work)', f'faiss {faiss.__version__}',
                       f'{faiss.omp_get_max_threads()} OpenMP threads for building; Python '
                       f'{platform.python_version()}. Total wall time {wall_s / 60:.1f} min.'), '',
        'Synthetic route descriptors (smooth walk along the route, common component, decaying spectrum) '
        'and noisy revisits as queries; recall@10 = overlap of the approximate top-10 with the exact '
        'top-10 of the same query. Latency: one query per call (as the node queries), p50/p95 after '
        'warm-up; "excl." = with a 30 s temporal-exclusion window (ID-range selector). Speed-up = exact '
        'p50 / this p50, measured in the same run. Bytes/place: saved `index.faiss` size / places; '
        'RSS/place: growth of resident memory during the build (index + metadata) / places.', '',
        '| places | dim | index | search | build s | index B/place | RSS B/place | p50 ms | p95 ms '
        '| p50 excl. ms | speed-up | recall@10 |',
        '|---:|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|',
    ]
    for r in rows:
        lines.append(f'| {r.places:,} | {r.dimension} | {r.index} | {r.search} | {r.build_s:.1f} | '
                     f'{r.bytes_per_place:,.0f} | {r.rss_per_place:,.0f} | {r.p50_ms:.3f} | {r.p95_ms:.3f} | '
                     f'{r.p50_excluded_ms:.3f} | {r.speedup:.1f}x | {r.recall10:.3f} |')
    lines += ['', 'Save / verified load (SHA-256 of every file) times:', '']
    lines += [f'- {entry}' for entry in log]
    lines += _city_scale(rows)
    return '\n'.join(lines) + '\n'


def _city_scale(rows: Sequence[Row]) -> list[str]:
    """Memory a city-scale map needs, from the index bytes per place measured in this run."""
    lines = ['', '## What a city-scale map needs', '',
             'A city: about 1,000 km of roads at one place per metre is 1M places per traverse; '
             'several traverses or conditions make 5-10M. Index memory (RAM) = places x bytes per '
             'place; per-place metadata in SQLite adds about 100 B. Full-dimension rows are '
             '4 B x dimension (NetVLAD 256 x 128 = 32768-d); the others are measured above.', '',
             '| descriptor | index | B/place | 1M places | 10M places |', '|---|---|---:|---:|---:|']
    estimates = [(32768, 'exact (flat)', 4 * 32768), (4096, 'exact (flat)', 4 * 4096)]
    measured: dict[tuple[int, str], float] = {}
    for row in rows:  # the largest map of each dimension and index gives the per-place cost
        measured[(row.dimension, row.index)] = row.bytes_per_place
    estimates += [(dim, name, size) for (dim, name), size in sorted(measured.items()) if dim <= 4096]
    for dimension, name, size in estimates:
        lines.append(f'| {dimension}-d | {name} | {size:,.0f} | {size * 1e6 / 2**30:,.1f} GiB | '
                     f'{size * 1e7 / 2**30:,.1f} GiB |')
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark and write the results file."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--sizes', default='10000:512,100000:512',
                        help='comma-separated PLACES:DIMENSION map sizes (default: a modest run)')
    parser.add_argument('--queries', type=int, default=500, help='revisit queries per size')
    parser.add_argument('--repeats', type=int, default=3, help='latency passes over the queries')
    parser.add_argument('--threads', type=int, default=2, help='FAISS OpenMP threads')
    parser.add_argument('--out', type=Path, default=RESULTS, help='results Markdown file')
    parser.add_argument('--indexes', default='hnsw,ivfpq',
                        help='approximate index types to build (exact always runs as the baseline)')
    parser.add_argument('--hnsw', default='32:80', help='HNSW build parameters M:EF_CONSTRUCTION')
    parser.add_argument('--ef-search', default='64,128,256,512', help='HNSW ef_search values to sweep')
    args = parser.parse_args(argv)
    hnsw_m, ef_construction = (int(v) for v in args.hnsw.split(':'))
    choices = Choices(indexes=frozenset(args.indexes.split(',')), hnsw_m=hnsw_m,
                      ef_construction=ef_construction,
                      ef_search=tuple(int(v) for v in args.ef_search.split(',')))
    faiss.omp_set_num_threads(args.threads)
    sizes = [tuple(int(v) for v in item.split(':')) for item in args.sizes.split(',')]
    for places, dimension in sizes:
        gigabytes = places * dimension * 4 * 3 / 2**30  # descriptors + exact + one approximate
        if gigabytes > 20:
            parser.error(f'{places}x{dimension} needs about {gigabytes:.0f} GB; this machine has 24 GB')
    command = command_line(__file__, argv)
    start = time.perf_counter()
    rows: list[Row] = []
    log: list[str] = []
    for places, dimension in sizes:
        rows += bench_size(places, dimension, args.queries, args.repeats, choices, log)
        gc.collect()
    write_results(args.out, _markdown(rows, log, command, time.perf_counter() - start))
    print(f'wrote {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
