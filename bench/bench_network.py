"""Benchmark: batch-1 latency of the FE-Fusion network, eager fp32 against the optimized paths.

Every inference path of :mod:`fe_fusion_vpr_ros.network.inference` (eager fp32 as the
baseline, ``fp32_frozen``, ``bf16_frozen`` where the CPU has bf16 units, optionally
``torch.compile``) runs the full network at 256x256, batch 1, on ``--threads`` threads, in
the same process. After a warm-up the paths are timed in interleaved rounds (one call of
each per round), so load from other processes on a shared machine hits all of them alike;
p50/p90 of wall time and the speed-up of p50 over eager are reported. Accuracy of each
path against eager is the descriptor cosine similarity on textured inputs, with NetVLAD
first fitted by k-means to the network's own features (with random centroids every
descriptor looks alike and any path would "match"). Parameter count and FLOPs
(``torch.utils.flop_counter.FlopCounterMode``, multiply-add = 2 FLOPs) are reported per
part. Results and the exact command go to ``bench/results/bench_network.md``.

Targets (issue 5): optimized p50 < 40 ms and >= 1.5x eager on this machine class.
"""

from __future__ import annotations

import argparse
import functools
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch
from torch.nn.functional import avg_pool2d, cosine_similarity
from torch.utils.flop_counter import FlopCounterMode

from fe_fusion_vpr_ros.atomic import atomic_write_text
from fe_fusion_vpr_ros.network import FEFusionNet, build_model
from fe_fusion_vpr_ros.network.clustering import initialize_netvlad
from fe_fusion_vpr_ros.network.inference import DescriptorExtractor, cpu_has_bf16_units

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / 'bench' / 'results' / 'bench_network.md'


@dataclass(frozen=True)
class PathResult:
    name: str
    p50_ms: float
    p90_ms: float
    min_ms: float
    cosine_min: float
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
    parser.add_argument('--output', type=Path, default=RESULTS)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    load_before = os.getloadavg()

    model = build_model(seed=0).eval()
    frames, events = _textured_inputs(12, args.size, seed=0)
    initialize_netvlad(model, [(frames[:6], events[:6]), (frames[6:], events[6:])], per_image=100)
    frame, event = frames[:1], events[:1]
    flops = _flops_by_part(model, frame, event)
    parameters = sum(p.numel() for p in model.parameters())
    with torch.no_grad():
        reference = model(frames[:8], events[:8])

    names = ['eager', 'fp32_frozen'] + (['bf16_frozen'] if cpu_has_bf16_units() else [])
    runners: dict[str, Callable[[], object]] = {}
    extractors: dict[str, DescriptorExtractor] = {}
    setup: dict[str, float] = {}
    cosines: dict[str, float] = {}
    for name in names:
        start = time.perf_counter()
        extractor = DescriptorExtractor(model, optimization=name, device='cpu')
        for _ in range(args.warmup):
            extractor(frame, event)
        setup[name] = time.perf_counter() - start
        cosines[name] = float(cosine_similarity(extractor(frames[:8], events[:8]), reference).min())
        extractors[name] = extractor
        runners[name] = functools.partial(extractor, frame, event)
    if args.compile:
        _add_compiled(model, frame, event, frames[:8], events[:8], reference, args.warmup, runners, setup, cosines)

    times = _time_interleaved(runners, args.rounds)
    results = [PathResult(name, statistics.median(t), _percentile(t, 0.9), min(t), cosines[name], setup[name])
               for name, t in times.items()]
    batch_frames, batch_events = _textured_inputs(args.batch, args.size, seed=1)
    batch_runners = {name: functools.partial(extractor, batch_frames, batch_events)
                     for name, extractor in extractors.items()}
    for run in batch_runners.values():
        run()  # trace for this batch shape, warm up
    batch_times = _time_interleaved(batch_runners, max(3, args.rounds // 6))
    throughput = {name: args.batch * 1000 / statistics.median(t) for name, t in batch_times.items()}
    report = _report(args, results, throughput, flops, parameters, load_before, os.getloadavg())
    print(report)
    atomic_write_text(args.output, report)
    return 0


def _add_compiled(model: FEFusionNet, frame: torch.Tensor, event: torch.Tensor, frames: torch.Tensor,
                  events: torch.Tensor, reference: torch.Tensor, warmup: int,
                  runners: dict[str, Callable[[], object]], setup: dict[str, float],
                  cosines: dict[str, float]) -> None:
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
        cosines[name] = float(cosine_similarity(run(frames, events), reference).min())
        runners[name] = run


def _report(args: argparse.Namespace, results: list[PathResult], throughput: dict[str, float],
            flops: dict[str, float], parameters: int, load_before: tuple[float, ...],
            load_after: tuple[float, ...]) -> str:
    eager = next(r for r in results if r.name == 'eager')
    cache = os.environ.get('TORCHINDUCTOR_CACHE_DIR')
    command = (f'TORCHINDUCTOR_CACHE_DIR={cache} ' if cache else '') + '.venv/bin/python bench/bench_network.py '
    command += ' '.join(sys.argv[1:])
    lines = [
        '# bench_network: FE-Fusion network latency, batch 1',
        '',
        f'Command: `{command.strip()}`',
        '',
        f'Machine: {_cpu_name()}, {os.cpu_count()} logical CPUs, torch {torch.__version__}, '
        f'{args.threads} threads, bf16 units (AMX/AVX512-BF16): {cpu_has_bf16_units()}, '
        f'Python {platform.python_version()}; load average {load_before[0]:.1f} before, '
        f'{load_after[0]:.1f} after (other processes share the cores).',
        '',
        f'Input {args.size}x{args.size}, full network `fe_fusion` (descriptor 32768); '
        f'{args.rounds} interleaved rounds after {args.warmup} warm-up calls per path.',
        '',
        f'Parameters: {parameters:,} ({parameters * 4 / 2**20:.1f} MiB fp32).',
        '',
        'FLOPs (multiply-add = 2): ' + ', '.join(f'{name} {value / 1e9:.3f} G' for name, value in flops.items()),
        '',
        '| path | p50 ms | p90 ms | min ms | speed-up (p50 vs eager) | min cosine to eager | setup s |',
        '|---|---|---|---|---|---|---|',
    ]
    for r in results:
        lines.append(f'| {r.name} | {r.p50_ms:.1f} | {r.p90_ms:.1f} | {r.min_ms:.1f} | '
                     f'{eager.p50_ms / r.p50_ms:.2f}x | {r.cosine_min:.4f} | {r.setup_s:.1f} |')
    lines += ['', 'setup s: building the path plus the warm-up calls (tracing, or torch.compile, which '
              'reuses its on-disk cache: set TORCHINDUCTOR_CACHE_DIR to an empty directory for a cold compile).']
    best = min(results, key=lambda r: r.p50_ms)
    lines += ['', f'Effective throughput at batch 1 (p50): eager {flops["total"] / eager.p50_ms / 1e6:.0f} GFLOP/s, '
              f'{best.name} {flops["total"] / best.p50_ms / 1e6:.0f} GFLOP/s; 40 ms needs '
              f'{flops["total"] / 40e-3 / 1e9:.0f} GFLOP/s sustained on {args.threads} threads. '
              f'Target (p50 < 40 ms and >= 1.5x eager): '
              f'{"met" if best.p50_ms < 40 and eager.p50_ms / best.p50_ms >= 1.5 else "not met"} by {best.name} '
              'in this run.',
              '', f'Batch inference (batch {args.batch}, median of interleaved rounds): '
              + ', '.join(f'{name} {value:.1f} frames/s' for name, value in throughput.items()) + '.', '']
    return '\n'.join(lines)


def _cpu_name() -> str:
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or 'unknown CPU'


if __name__ == '__main__':
    sys.exit(main())
