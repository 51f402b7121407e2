"""Benchmark: per-keyframe latency of the live pipeline (what vpr_node does per keyframe).

One keyframe = preprocess (crop/resize/normalize frame and event counts) + network (+ the
PCA-whitening of a trained checkpoint, with ``--pca-dim``) + map search with the
recent-places exclusion + add to the map (slam mode), i.e.
:meth:`LoopClosurePipeline.process`. Keyframes come from a simulated daytime stretch
(DAVIS346 frames and their interval events), cycled with advancing stamps when more are
timed than simulated.

The map is one slam map shared by every path, pre-filled with ``--map-size`` synthetic
route descriptors (:mod:`fe_fusion_vpr_ros.testing.synthetic_routes`: smooth walk, common
component, decaying spectrum; the generator of ``bench_database.py``) stamped far in the
past, so the exclusion window never hides them. At the default settings a slam map starts exact and is
rebuilt as HNSW once it holds ``index_upgrade_places`` (10,000) places; a pre-filled map at
or above that size is rebuilt here before timing (the build time is reported), as the node
would have done while the map grew, so what is timed is the steady state.

Each inference path (``--paths``; default every one this machine offers) is measured in the
same run, interleaved keyframe by keyframe (load from other processes hits all alike), after
warm-up, and reported as a ratio against the first path (the baseline, ``eager`` by
default): p50, p90, p99, max. ``--sustain-s`` then streams keyframes every
``--interval-s`` seconds (0.04 = 25 Hz) for that long into the node's
:class:`~fe_fusion_vpr_ros.pipeline.NewestKeyframeWorker` on the path with the lowest
p50 and reports the rate it sustained (processed keyframes per second; a keyframe replaced
while it waited is dropped, as in the node).

``--pca-dim N`` puts a PCA-whitening of N outputs on the network, as a trained checkpoint
has (the trainer's default ``pca_dim`` is 4096), so map and queries are N-d. Its matrix is
a random Gaussian projection of that shape (a fitted PCA needs more than N real
descriptors to fit): the run time of ``normalize(A x + b)`` is the same, the descriptors are
not a trained network's. Without it the map holds the untrained default network's
32768-d descriptors (128 KiB per place: a 100k-place map would need 13 GiB, twice that
while it is rebuilt as HNSW).

Results and the command go to ``bench/results/bench_pipeline.md`` (``--output`` to change),
under the hand-written notes kept below the generated part.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import os
import platform
import resource
import sys
import threading
import time
from pathlib import Path

import numpy as np
import torch
from _common import command_line, cpu_kind, machine_header, write_results

from fe_fusion_vpr_ros.database import Place, PlaceDatabase, TemporalExclusion
from fe_fusion_vpr_ros.events import EventFrame, accumulate_counts
from fe_fusion_vpr_ros.network import DescriptorExtractor, build_model
from fe_fusion_vpr_ros.network.inference import OPTIMIZATIONS
from fe_fusion_vpr_ros.network.pca import PCAWhitening
from fe_fusion_vpr_ros.pipeline import Keyframe, LoopClosurePipeline, NewestKeyframeWorker, PipelineConfig
from fe_fusion_vpr_ros.pipeline.components import with_fingerprint
from fe_fusion_vpr_ros.preprocess import InputPreprocessor
from fe_fusion_vpr_ros.sim import SimulationConfig, TraverseSimulation
from fe_fusion_vpr_ros.testing.synthetic_routes import synthetic_route
from fe_fusion_vpr_ros.verification import extract_features

RESULTS = Path(__file__).resolve().parent / 'results' / 'bench_pipeline.md'
ALL_PATHS = ('eager', 'fp32_frozen', 'bf16_frozen', 'openvino', 'openvino_bf16')
SIMULATED_RATE_HZ = 5.0
FILL_CHUNK = 10_000


def _keyframes(count: int, distinct: int, interval_s: float) -> list[Keyframe]:
    """``count`` keyframes ``interval_s`` apart: ``distinct`` simulated ones, cycled."""
    simulated = min(count, distinct)
    frames = list(TraverseSimulation(7, 'daytime', 1, route_length=200.0,
                                     config=SimulationConfig(frame_rate_hz=SIMULATED_RATE_HZ,
                                                             duration_s=simulated / SIMULATED_RATE_HZ + 0.2)))
    base = []
    for previous, frame in itertools.pairwise(frames):
        counts = accumulate_counts(frame.events, width=frame.image.shape[1], height=frame.image.shape[0])
        event_frame = EventFrame(stamp_ns=frame.stamp_ns, start_ns=previous.stamp_ns, counts=counts,
                                 event_count=int(counts.sum()), empty=not counts.any(), complete=True,
                                 clipped=False)
        base.append(Keyframe(frame.stamp_ns, frame.image.astype(np.float32) / 255.0, event_frame,
                             (frame.x, frame.y, frame.z)))
    base = base[:simulated]
    start, step = base[0].stamp_ns, round(interval_s * 1e9)
    return [dataclasses.replace(base[i % len(base)], stamp_ns=start + i * step) for i in range(count)]


def _shared_map(dimension: int, fingerprint: str, size: int, config: PipelineConfig,
                log: list[str]) -> PlaceDatabase:
    """A slam map of ``size`` synthetic places, rebuilt as the default settings would have it."""
    database = PlaceDatabase.create(dimension, fingerprint, config.index_type)
    if size:
        started = time.perf_counter()
        route = synthetic_route(size, dimension, 1, seed=0).map_descriptors
        for first in range(0, size, FILL_CHUNK):  # stamps far in the past: never excluded
            rows = route[first:first + FILL_CHUNK]
            database.add(rows, [Place(stamp_ns=first + i) for i in range(len(rows))])
        del route
        log.append(f'map filled with {size:,} places ({dimension}-d, {config.index_type}) in '
                   f'{time.perf_counter() - started:.1f} s')
    if config.index_upgrade_places and size >= config.index_upgrade_places:
        started = time.perf_counter()
        database.rebuild_index(config.index_upgrade_type)  # what the pipeline does in the background
        log.append(f'rebuilt as {database.index_spec.kind} {dict(database.index_spec.params)} '
                   f'(index_upgrade_places {config.index_upgrade_places}) in {time.perf_counter() - started:.1f} s')
    return database


def _random_pca(input_dim: int, output_dim: int) -> PCAWhitening:
    """A projection with the shape (and run time) of a fitted PCA-whitening; not a fitted one."""
    generator = torch.Generator().manual_seed(0)
    matrix = torch.randn(output_dim, input_dim, generator=generator) / input_dim ** 0.5
    return PCAWhitening(matrix.contiguous(), torch.zeros(output_dim), -0.5)


def _percentile_ms(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values) * 1e3, q))


def _sustain(pipeline: LoopClosurePipeline, keyframes: list[Keyframe], interval_s: float) -> dict[str, float]:
    """Stream ``keyframes`` every ``interval_s`` (wall clock) into the node's worker."""
    latencies: list[float] = []
    errors: list[Exception] = []
    done = threading.Event()
    processed = 0

    def on_result(result: object) -> None:
        nonlocal processed
        processed += 1
        latencies.append(result.latency_s)  # type: ignore[attr-defined]
        if processed + worker.dropped >= len(keyframes):
            done.set()

    worker = NewestKeyframeWorker(pipeline.process, on_result, errors.append)
    started = time.perf_counter()
    for i, keyframe in enumerate(keyframes):
        delay = started + i * interval_s - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        worker.submit(keyframe)
    offered_s = time.perf_counter() - started
    done.wait(timeout=60.0)
    elapsed = time.perf_counter() - started
    worker.stop()
    if errors:
        raise errors[0]
    return {'offered': len(keyframes), 'processed': processed, 'dropped': worker.dropped, 'seconds': elapsed,
            'rate_hz': processed / elapsed, 'offered_hz': len(keyframes) / offered_s,
            'p50_ms': _percentile_ms(latencies, 50), 'p99_ms': _percentile_ms(latencies, 99),
            'max_ms': max(latencies) * 1e3}


def _stages(pipeline: LoopClosurePipeline, keyframes: list[Keyframe]) -> dict[str, float]:
    """p50 ms of each stage of :meth:`LoopClosurePipeline.process`, timed one by one (searches only: no adds)."""
    extractor, database, config = pipeline.extractor, pipeline.database, pipeline.config
    height, width = keyframes[0].gray.shape
    preprocessor = InputPreprocessor.for_model(extractor.config, sensor_height=height, sensor_width=width)
    pca, times = extractor.pca, {name: [] for name in ('preprocess', 'network', 'pca', 'search', 'features')}
    exclusion = TemporalExclusion(window_ns=round(config.exclude_recent_s * 1e9))
    for keyframe in keyframes:
        started = time.perf_counter()
        frame, events = preprocessor.frame(keyframe.gray), preprocessor.events(keyframe.event_frame.counts)
        times['preprocess'].append(time.perf_counter() - started)
        extractor.pca = None
        try:
            started = time.perf_counter()
            descriptor = extractor(frame, events)
            times['network'].append(time.perf_counter() - started)
        finally:
            extractor.pca = pca
        if pca is not None:
            started = time.perf_counter()
            descriptor = extractor.project(descriptor)  # as the path does it (int8 weights on openvino)
            times['pca'].append(time.perf_counter() - started)
        started = time.perf_counter()
        database.search(descriptor.numpy(), config.k, exclusion=exclusion, query_stamps_ns=[keyframe.stamp_ns])
        times['search'].append(time.perf_counter() - started)
        if config.verify and config.map_mode == 'slam':  # a slam map stores every keyframe's features
            started = time.perf_counter()
            extract_features(keyframe.gray, keyframe.event_frame.counts)
            times['features'].append(time.perf_counter() - started)
    return {name: _percentile_ms(values, 50) for name, values in times.items() if values}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--paths', default=','.join(p for p in ALL_PATHS if p in OPTIMIZATIONS),
                        help='inference paths, comma-separated; the first is the baseline')
    parser.add_argument('--keyframes', type=int, default=30, help='timed keyframes per path')
    parser.add_argument('--warmup', type=int, default=5, help='untimed keyframes per path first')
    parser.add_argument('--distinct', type=int, default=40, help='simulated keyframes (cycled beyond that)')
    parser.add_argument('--map-size', type=int, default=1000, help='places in the map before timing')
    parser.add_argument('--pca-dim', type=int, default=0,
                        help='PCA-whitening outputs, as a trained checkpoint (random projection); 0 = none')
    parser.add_argument('--threads', type=int, default=2, help='torch (and OpenVINO) threads')
    parser.add_argument('--sustain-s', type=float, default=0.0,
                        help='stream keyframes this long on the fastest path; 0 = skip')
    parser.add_argument('--interval-s', type=float, default=0.04, help='keyframe interval of the stream (25 Hz)')
    parser.add_argument('--stage-keyframes', type=int, default=30,
                        help='keyframes timed stage by stage on the fastest path; 0 = skip')
    parser.add_argument('--output', type=Path, default=RESULTS, help='Markdown results file')
    args = parser.parse_args(argv)
    command = command_line(__file__, argv)
    paths = args.paths.split(',')
    wall_started = time.perf_counter()
    log: list[str] = []
    config = PipelineConfig(torch_threads=args.threads, exclude_recent_s=30.0, k=5,
                            keyframe_interval_s=args.interval_s)
    model = build_model(config.model, seed=config.seed).eval()
    pca = _random_pca(model.descriptor_dim, args.pca_dim) if args.pca_dim else None
    pipelines: dict[str, LoopClosurePipeline] = {}
    for name in paths:
        started = time.perf_counter()
        extractor = with_fingerprint(DescriptorExtractor(model, pca=pca, device='cpu', optimization=name))
        pipelines[name] = LoopClosurePipeline(dataclasses.replace(config, optimization=name), extractor=extractor)
        log.append(f'{name}: extractor ready in {time.perf_counter() - started:.1f} s')
        print(log[-1], flush=True)
    first = pipelines[paths[0]].extractor
    database = _shared_map(first.descriptor_dim, first.fingerprint, args.map_size, config, log)
    print(*log[-2:], sep='\n', flush=True)
    for pipeline in pipelines.values():
        pipeline.database = database
    sustain_count = round(args.sustain_s / args.interval_s)
    keyframes = _keyframes(args.warmup + args.keyframes + sustain_count, args.distinct, args.interval_s)
    timed, streamed = keyframes[:args.warmup + args.keyframes], keyframes[args.warmup + args.keyframes:]
    for pipeline in pipelines.values():
        for keyframe in timed[:args.warmup]:
            pipeline.process(keyframe)
    latencies: dict[str, list[float]] = {name: [] for name in paths}
    load_before = os.getloadavg()[0]
    for keyframe in timed[args.warmup:]:  # interleaved: load changes hit every path alike
        for name, pipeline in pipelines.items():
            started = time.perf_counter()
            pipeline.process(keyframe)
            latencies[name].append(time.perf_counter() - started)
    load_after = os.getloadavg()[0]
    fastest = min(paths, key=lambda name: _percentile_ms(latencies[name], 50))
    print(f'timed {len(timed) - args.warmup} keyframes per path; fastest: {fastest}', flush=True)
    stages = _stages(pipelines[fastest], timed[args.warmup:][:args.stage_keyframes]) if args.stage_keyframes else {}
    sustained = _sustain(pipelines[fastest], streamed, args.interval_s) if streamed else None
    index = database.index_spec
    peak_rss_gib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # KiB on Linux
    baseline = _percentile_ms(latencies[paths[0]], 50)
    descriptor = (f'{first.descriptor_dim}-d (PCA-whitening {model.descriptor_dim} -> {args.pca_dim}, '
                  'random projection of a trained checkpoint\'s shape)' if pca is not None
                  else f'{first.descriptor_dim}-d (no PCA)')
    lines = [
        '# bench_pipeline: per-keyframe latency of LoopClosurePipeline.process', '',
        f'Command: `{command}`', '',
        machine_header(cpu_kind(), f'{os.cpu_count()} CPUs (shared with other work)', f'torch {torch.__version__}',
                       f'{args.threads} threads', f'Python {platform.python_version()}; load average '
                       f'{load_before:.1f} before the timed keyframes, {load_after:.1f} after. Total wall time '
                       f'{time.perf_counter() - wall_started:.0f} s; peak RSS {peak_rss_gib:.1f} GiB.'),
        '',
        f'Network: {config.model} (untrained, seed {config.seed}), '
        f'{model.config.input.height}x{model.config.input.width} input, descriptors {descriptor}. '
        f'Map: {len(database):,} places at the end ({args.map_size:,} synthetic before timing, shared by the paths), '
        f'index {index.kind} {dict(index.params)}; k={config.k}, {config.exclude_recent_s:g} s exclusion window. '
        f'{args.keyframes} keyframes per path after {args.warmup} warm-up, interleaved. '
        f'Baseline: {paths[0]}.', '',
        *[f'- {entry}' for entry in log], '',
        '| path | p50 ms | p90 ms | p99 ms | max ms | speed-up (p50 vs baseline) |', '|---|---|---|---|---|---|',
    ]
    for name, values in latencies.items():
        p50 = _percentile_ms(values, 50)
        lines.append(f'| {name} | {p50:.1f} | {_percentile_ms(values, 90):.1f} | {_percentile_ms(values, 99):.1f} | '
                     f'{max(values) * 1e3:.1f} | {baseline / p50:.2f}x |')
    if stages:
        lines += ['', f'Stages on the fastest path ({fastest}), p50 of {args.stage_keyframes} keyframes timed one '
                  'stage at a time (verifying candidates and the add to the map not included; both are in the '
                  'table above): '
                  + ', '.join(f'{name} {ms:.1f} ms' for name, ms in stages.items()) + '.']
    if sustained is not None:
        lines += ['', f'Sustained stream on the fastest path ({fastest}): {sustained["offered"]} keyframes offered '
                  f'every {args.interval_s * 1e3:g} ms ({1 / args.interval_s:g} Hz) through NewestKeyframeWorker: '
                  f'{sustained["processed"]} processed, {sustained["dropped"]} dropped in {sustained["seconds"]:.1f} s '
                  f'= **{sustained["rate_hz"]:.1f} keyframes/s sustained** (offered {sustained["offered_hz"]:.1f}/s); '
                  f'latency p50 {sustained["p50_ms"]:.1f} ms, p99 {sustained["p99_ms"]:.1f} ms, '
                  f'max {sustained["max_ms"]:.1f} ms.']
    write_results(args.output, '\n'.join(lines) + '\n', keep_notes=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
