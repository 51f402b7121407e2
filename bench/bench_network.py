"""Benchmark: batch-1 latency of the FE-Fusion network, eager fp32 against the optimized paths.

Every inference path of :mod:`fe_fusion_vpr_ros.network.inference` (eager fp32 as the
baseline, ``fp32_frozen``, ``bf16_frozen`` where the CPU has bf16 units, ``openvino`` and
``openvino_bf16`` where OpenVINO is installed, optionally ``torch.compile``) runs the full
network at 256x256, batch 1, on ``--threads`` threads, in the same process. After a
warm-up the paths are timed in interleaved rounds (one call of each per round), so load
from other processes on a shared machine hits all of them alike; p50/p90 of wall time and
the speed-up of p50 over eager are reported. Accuracy of each path against eager is the
descriptor cosine similarity (min and mean) on textured inputs, with NetVLAD
first fitted by k-means to the network's own features (with random centroids every
descriptor looks alike and any path would "match"). Parameter count and FLOPs
(``torch.utils.flop_counter.FlopCounterMode``, multiply-add = 2 FLOPs) are reported per
part, and set against the machine's measured GEMM peak (a large ``torch.mm``, fp32 and
bf16, on the same threads): what a convolution network could reach at best. Results and
the exact command go to ``bench/results/bench_network.md``.

The OpenVINO export goes to a fresh temporary cache directory unless
``$FE_FUSION_VPR_CACHE_DIR`` is set, so the ``openvino`` setup time is a cold export (and
``openvino_bf16``'s, which reuses it, a cache hit); a second cached start is timed too.
OpenVINO's thread pool (TBB) and torch's (OpenMP) both live in the process and the machine
is shared with other processes: the load average before and after is reported.

Targets: (issue 5) optimized p50 < 40 ms and >= 1.5x eager on this machine class;
(issue 14) p50 <= 20 ms on 2 cores on the fastest path, with descriptors within the
bf16 path's accuracy (cosine to eager >= bf16_frozen's on the same inputs).
"""

from __future__ import annotations

import argparse
import functools
import os
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch
from _common import command_line, cpu_model, cpuinfo, machine_header, write_results
from torch.nn.functional import avg_pool2d, cosine_similarity
from torch.utils.flop_counter import FlopCounterMode

from fe_fusion_vpr_ros.network import FEFusionNet, build_model
from fe_fusion_vpr_ros.network.clustering import initialize_netvlad
from fe_fusion_vpr_ros.network.inference import OPTIMIZATIONS, DescriptorExtractor, cpu_has_bf16_units
from fe_fusion_vpr_ros.network.runtime_export import CACHE_ENV

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / 'bench' / 'results' / 'bench_network.md'


@dataclass(frozen=True)
class PathResult:
    name: str
    p50_ms: float
    p90_ms: float
    min_ms: float
    cosine_min: float
    cosine_mean: float
    setup_s: float


def _textured_inputs(count: int, size: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Multi-scale smoothed noise frames and sparse event counts (normalized like real inputs)."""
    generator = torch.Generator().manual_seed(seed)
    noise = torch.rand(count, 1, size, size, generator=generator)
    frames = sum(avg_pool2d(noise, k, stride=1, padding=k // 2, count_include_pad=False) for k in (3, 9, 27))
    frames = (frames - frames.mean()) / frames.std()
    edges = (frames - frames.roll(2, dims=3)).abs()
    events = torch.cat([(edges > 0.5).float(), (edges > 1.0).float()], dim=1) * 0.3
    return frames, events


def _flops_by_part(model: FEFusionNet, frame: torch.Tensor, events: torch.Tensor) -> dict[str, float]:
    counter = FlopCounterMode(display=False)
    with counter, torch.no_grad():
        model(frame, events)
    counts = {name: sum(ops.values()) for name, ops in counter.get_flop_counts().items()}
    total = counter.get_total_flops()
    parts = {'TSFE-Net': counts.get('FEFusionNet.tsfe', 0), 'MSF-Net': counts.get('FEFusionNet.msf', 0),
             'DRW-Net': counts.get('FEFusionNet.aggregation', 0)}
    parts['NetVLAD x3'] = total - sum(parts.values())
    parts['total'] = total
    return parts


def _time_interleaved(runners: dict[str, Callable[[], object]], rounds: int) -> dict[str, list[float]]:
    times: dict[str, list[float]] = {name: [] for name in runners}
    for _ in range(rounds):
        for name, run in runners.items():
            start = time.perf_counter()
            run()
            times[name].append((time.perf_counter() - start) * 1000)
    return times


def _gemm_peak(dtype: torch.dtype, size: int) -> float:
    """FLOP/s of the best of a few ``size``-square matrix products: the practical compute peak."""
    a, b = torch.randn(size, size).to(dtype), torch.randn(size, size).to(dtype)
    torch.mm(a, b)
    best = min(_timed(functools.partial(torch.mm, a, b)) for _ in range(10))
    return 2 * size**3 / best


def _nominal_peaks(threads: int) -> dict[str, float]:
    """FLOP/s the cores could do at their nominal clock: AVX-512 fp32 (2 FMA units x 16 lanes x 2)
    and AMX bf16 (1024 per cycle), where /proc/cpuinfo lists them; empty when it cannot tell."""
    flags = (cpuinfo('flags') or '').split()
    mhz = float(cpuinfo('cpu MHz') or 0.0)
    per_cycle = {'fp32': 64 if 'avx512f' in flags else 0, 'bf16': 1024 if 'amx_bf16' in flags else 0}
    return {dtype: flops * mhz * 1e6 * threads for dtype, flops in per_cycle.items() if flops and mhz}


def _timed(run: Callable[[], object]) -> float:
    start = time.perf_counter()
    run()
    return time.perf_counter() - start


def _percentile(values: list[float], fraction: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(fraction * (len(ordered) - 1)))]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--threads', type=int, default=2)
    parser.add_argument('--size', type=int, default=256)
    parser.add_argument('--rounds', type=int, default=30, help='timed interleaved rounds')
    parser.add_argument('--warmup', type=int, default=5)
    parser.add_argument('--batch', type=int, default=8, help='batch size of the throughput rounds')
    parser.add_argument('--compile', action='store_true', help='also time torch.compile (about a minute)')
    parser.add_argument('--paths', default='',
                        help='inference paths, comma-separated, eager first (default: those this CPU runs natively; '
                        'bf16 paths only with bf16 units)')
    parser.add_argument('--output', type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix='bench_network_cache-') as scratch:
        if not os.environ.get(CACHE_ENV):
            os.environ[CACHE_ENV] = scratch  # a cold export; removed with the directory
        return _run(args, load_before)


def _run(args: argparse.Namespace, load_before: tuple[float, ...]) -> int:

    model = build_model(seed=0).eval()
    frames, events = _textured_inputs(12, args.size, seed=0)
    initialize_netvlad(model, [(frames[:6], events[:6]), (frames[6:], events[6:])], per_image=100)
    frame, event = frames[:1], events[:1]
    flops = _flops_by_part(model, frame, event)
    parameters = sum(p.numel() for p in model.parameters())
    with torch.no_grad():
        reference = model(frames[:8], events[:8])

    bf16 = cpu_has_bf16_units()
    if args.paths:
        names = args.paths.split(',')
        if names[0] != 'eager' or any(name not in OPTIMIZATIONS for name in names):
            print(f'--paths {args.paths}: expected eager first, then paths of {sorted(OPTIMIZATIONS)}', file=sys.stderr)
            return 2
    else:
        names = ['eager', 'fp32_frozen'] + (['bf16_frozen'] if bf16 else [])
        names += [name for name in ('openvino', 'openvino_bf16')
                  if name in OPTIMIZATIONS and (bf16 or name == 'openvino')]
    runners: dict[str, Callable[[], object]] = {}
    extractors: dict[str, DescriptorExtractor] = {}
    setup: dict[str, float] = {}
    cosines: dict[str, tuple[float, float]] = {}
    for name in names:
        start = time.perf_counter()
        extractor = DescriptorExtractor(model, optimization=name, device='cpu')
        for _ in range(args.warmup):
            extractor(frame, event)
        setup[name] = time.perf_counter() - start
        similarity = cosine_similarity(extractor(frames[:8], events[:8]), reference)
        cosines[name] = (float(similarity.min()), float(similarity.mean()))
        extractors[name] = extractor
        runners[name] = functools.partial(extractor, frame, event)
    if args.compile:
        _add_compiled(model, frame, event, frames[:8], events[:8], reference, args.warmup, runners, setup, cosines)

    times = _time_interleaved(runners, args.rounds)
    results = [PathResult(name, statistics.median(t), _percentile(t, 0.9), min(t), *cosines[name], setup[name])
               for name, t in times.items()]
    cached_start = None
    if 'openvino' in extractors:
        cached_start = _timed(lambda: DescriptorExtractor(model, optimization='openvino', device='cpu')(frame, event))
    batch_frames, batch_events = _textured_inputs(args.batch, args.size, seed=1)
    batch_runners = {name: functools.partial(extractor, batch_frames, batch_events)
                     for name, extractor in extractors.items()}
    for run in batch_runners.values():
        run()  # trace for this batch shape, warm up
    batch_times = _time_interleaved(batch_runners, max(3, args.rounds // 6))
    throughput = {name: args.batch * 1000 / statistics.median(t) for name, t in batch_times.items()}
    peaks = {'fp32': _gemm_peak(torch.float32, 2048)}
    if bf16:
        peaks['bf16'] = _gemm_peak(torch.bfloat16, 4096)
    report = _report(args, results, throughput, flops, parameters, load_before, os.getloadavg(), peaks, cached_start)
    write_results(args.output, report)
    return 0


def _add_compiled(model: FEFusionNet, frame: torch.Tensor, event: torch.Tensor, frames: torch.Tensor,
                  events: torch.Tensor, reference: torch.Tensor, warmup: int,
                  runners: dict[str, Callable[[], object]], setup: dict[str, float],
                  cosines: dict[str, tuple[float, float]]) -> None:
    compiled = torch.compile(model)
    for name, dtype in (('torch.compile fp32', None), ('torch.compile bf16 autocast', torch.bfloat16)):
        def run(f: torch.Tensor = frame, e: torch.Tensor = event, dtype: torch.dtype | None = dtype) -> torch.Tensor:
            with torch.inference_mode(), torch.autocast('cpu', dtype=dtype or torch.bfloat16,
                                                        enabled=dtype is not None):
                return compiled(f, e).float()
        start = time.perf_counter()
        for _ in range(warmup):
            run()
        setup[name] = time.perf_counter() - start
        similarity = cosine_similarity(run(frames, events), reference)
        cosines[name] = (float(similarity.min()), float(similarity.mean()))
        runners[name] = run


def _report(args: argparse.Namespace, results: list[PathResult], throughput: dict[str, float],
            flops: dict[str, float], parameters: int, load_before: tuple[float, ...],
            load_after: tuple[float, ...], peaks: dict[str, float], cached_start: float | None) -> str:
    eager = next(r for r in results if r.name == 'eager')
    command = command_line(__file__, environment=('OMP_NUM_THREADS', 'TORCHINDUCTOR_CACHE_DIR'))
    lines = [
        '# bench_network: FE-Fusion network latency, batch 1',
        '',
        f'Command: `{command}`',
        '',
        machine_header(cpu_model(), f'{os.cpu_count()} logical CPUs', f'torch {torch.__version__}',
                       f'{args.threads} threads', f'bf16 units (AMX/AVX512-BF16): {cpu_has_bf16_units()}',
                       f'Python {platform.python_version()}; load average {load_before[0]:.1f} before, '
                       f'{load_after[0]:.1f} after (other processes share the cores).'),
        '',
        f'Input {args.size}x{args.size}, full network `fe_fusion` (descriptor 32768); '
        f'{args.rounds} interleaved rounds after {args.warmup} warm-up calls per path.',
        '',
        f'Parameters: {parameters:,} ({parameters * 4 / 2**20:.1f} MiB fp32).',
        '',
        'FLOPs (multiply-add = 2): ' + ', '.join(f'{name} {value / 1e9:.3f} G' for name, value in flops.items()),
        '',
        '| path | p50 ms | p90 ms | min ms | speed-up (p50 vs eager) | cosine to eager min / mean | setup s |',
        '|---|---|---|---|---|---|---|',
    ]
    for r in results:
        lines.append(f'| {r.name} | {r.p50_ms:.1f} | {r.p90_ms:.1f} | {r.min_ms:.1f} | '
                     f'{eager.p50_ms / r.p50_ms:.2f}x | {r.cosine_min:.4f} / {r.cosine_mean:.4f} | {r.setup_s:.1f} |')
    lines += ['', 'setup s: building the path plus the warm-up calls (tracing; torch.compile, which '
              'reuses its on-disk cache: set TORCHINDUCTOR_CACHE_DIR to an empty directory for a cold compile; '
              'for openvino the export to an empty cache, which openvino_bf16 then reads).']
    if cached_start is not None:
        lines += ['', f'A second start of the openvino path from the cache (read, compile, first call): '
                  f'{cached_start:.1f} s.']
    best = min(results, key=lambda r: r.p50_ms)
    lines += ['', f'Effective throughput at batch 1 (p50): eager {flops["total"] / eager.p50_ms / 1e6:.0f} GFLOP/s, '
              f'{best.name} {flops["total"] / best.p50_ms / 1e6:.0f} GFLOP/s; 40 ms needs '
              f'{flops["total"] / 40e-3 / 1e9:.0f} GFLOP/s sustained on {args.threads} threads. '
              f'Target (p50 < 40 ms and >= 1.5x eager): '
              f'{"met" if best.p50_ms < 40 and eager.p50_ms / best.p50_ms >= 1.5 else "not met"} by {best.name} '
              'in this run.',
              '', f'Batch inference (batch {args.batch}, median of interleaved rounds): '
              + ', '.join(f'{name} {value:.1f} frames/s' for name, value in throughput.items()) + '.']
    lines += ['', _issue14(results, flops['total'], peaks, args.threads), '']
    return '\n'.join(lines)


def _issue14(results: list[PathResult], total_flops: float, peaks: dict[str, float], threads: int) -> str:
    """The issue-14 verdicts: the 20 ms target against the machine's peak, and the accuracy bound."""
    best = min(results, key=lambda r: r.p50_ms)
    achieved = total_flops / best.p50_ms / 1e6
    text = (f'Issue 14 target (network p50 <= 20 ms on {threads} threads, fastest path): '
            f'{"met" if best.p50_ms <= 20 else "not met"} in this run: {best.name} {best.p50_ms:.1f} ms p50 '
            f'({best.min_ms:.1f} ms min) = {achieved:.0f} GFLOP/s; 20 ms needs {total_flops / 20e-3 / 1e9:.0f} '
            f'GFLOP/s. GEMM peak measured on {threads} threads (best of 10 square products, '
            'shared machine): ' + ', '.join(f'{dtype} {peak / 1e9:.0f} GFLOP/s' for dtype, peak in peaks.items())
            + f'; the fastest path reaches {achieved * 1e9 / max(peaks.values()):.0%} of the best.')
    nominal = _nominal_peaks(threads)
    if nominal:
        text += (' Nominal peak at the listed clock: '
                 + ', '.join(f'{dtype} {peak / 1e9:.0f} GFLOP/s' for dtype, peak in nominal.items())
                 + f' ({achieved * 1e9 / max(nominal.values()):.0%} of it reached).')
    by_name = {r.name: r for r in results}
    if 'openvino_bf16' in by_name and 'bf16_frozen' in by_name:
        fast, torch_bf16 = by_name['openvino_bf16'], by_name['bf16_frozen']
        met = fast.cosine_min >= torch_bf16.cosine_min and fast.cosine_mean >= torch_bf16.cosine_mean
        text += (f' Accuracy bound (cosine to eager >= bf16_frozen\'s): openvino_bf16 {fast.cosine_min:.4f} / '
                 f'{fast.cosine_mean:.4f} (min / mean) against {torch_bf16.cosine_min:.4f} / '
                 f'{torch_bf16.cosine_mean:.4f}: {"met" if met else "not met"}.')
    return text


if __name__ == '__main__':
    sys.exit(main())
