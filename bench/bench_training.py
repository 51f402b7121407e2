"""Benchmark: training throughput of FE-Fusion-VPR on CPU, eager fp32 against the faster paths.

One training step is what :mod:`fe_fusion_vpr_ros.training.trainer` runs: a forward pass of a
tuple batch (``--queries`` queries, their positives and ``--negatives`` negatives each), the
triplet ranking loss (margin 0.1), backward and an optimizer step. Measured in one process
on ``--threads`` threads, interleaved in rounds so a loaded machine slows every path alike:

- ``trainable=all`` (the whole network at 256x256): eager fp32 (baseline), channels-last,
  bf16 autocast, and ``torch.compile`` with ``--compile``;
- ``trainable=aggregation`` (NetVLAD + DRW-Net on cached MSF maps, what the demo trains):
  eager fp32 and bf16 autocast.

Reported: (query, negative) pairs per second and the speed-up over the eager path of the
same mode. Results, the machine and the exact command go to ``bench/results/bench_training.md``
(``--output``).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch
from _common import command_line, cpu_model, isa_flags, machine_header, write_results

from fe_fusion_vpr_ros.network import build_model
from fe_fusion_vpr_ros.network.inference import cpu_has_bf16_units
from fe_fusion_vpr_ros.training import triplet_ranking_loss

RESULTS = Path(__file__).resolve().parent / 'results' / 'bench_training.md'


def _step_fn(model: torch.nn.Module, forward: Callable[[], torch.Tensor], queries: int, negatives: int,
             autocast: bool) -> Callable[[], None]:
    optimizer = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-5)
    owners = torch.arange(queries).repeat_interleave(negatives)

    def step() -> None:
        context = torch.autocast('cpu', dtype=torch.bfloat16) if autocast else contextlib.nullcontext()
        with context:
            descriptors = forward().float()
        loss = triplet_ranking_loss(descriptors[:queries], descriptors[queries:2 * queries],
                                    descriptors[2 * queries:], owners, 0.1)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return step


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--threads', type=int, default=2)
    parser.add_argument('--queries', type=int, default=2, help='queries per step')
    parser.add_argument('--negatives', type=int, default=5, help='negatives per query')
    parser.add_argument('--rounds', type=int, default=4, help='timed rounds (one step of each path per round)')
    parser.add_argument('--size', type=int, default=256, help='network input side')
    parser.add_argument('--compile', action='store_true', help='also time torch.compile (slow to compile)')
    parser.add_argument('--output', type=Path, default=RESULTS, help='results file (Markdown)')
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    batch = args.queries * (2 + args.negatives)
    config = {'input': {'height': args.size, 'width': args.size}}
    frame, events = torch.randn(batch, 1, args.size, args.size), torch.rand(batch, 2, args.size, args.size)
    bf16 = cpu_has_bf16_units()
    paths: dict[str, Callable[[], None]] = {}

    full = build_model(config, seed=0).train()
    paths['all: eager fp32'] = _step_fn(full, lambda: full(frame, events), args.queries, args.negatives, False)
    last = build_model(config, seed=0).train().to(memory_format=torch.channels_last)
    frame_cl, events_cl = (t.contiguous(memory_format=torch.channels_last) for t in (frame, events))
    paths['all: channels-last'] = _step_fn(last, lambda: last(frame_cl, events_cl), args.queries, args.negatives,
                                           False)
    if bf16:
        auto = build_model(config, seed=0).train()
        paths['all: bf16 autocast'] = _step_fn(auto, lambda: auto(frame, events), args.queries, args.negatives, True)
    if args.compile:
        compiled_model = build_model(config, seed=0).train()
        compiled = torch.compile(compiled_model)
        paths['all: torch.compile'] = _step_fn(compiled_model, lambda: compiled(frame, events), args.queries,
                                               args.negatives, False)
    head = build_model(config, seed=0)
    with torch.no_grad():
        maps = [m.detach() for m in head.local_features(frame, events)]
    for part in (head.tsfe, head.msf):
        part.requires_grad_(False)
    paths['aggregation: eager fp32'] = _step_fn(head, lambda: head.aggregate(maps)[0], args.queries, args.negatives,
                                                False)
    if bf16:
        paths['aggregation: bf16 autocast'] = _step_fn(head, lambda: head.aggregate(maps)[0], args.queries,
                                                       args.negatives, True)
    for step in paths.values():  # warm-up (and compilation)
        step()
    times: dict[str, list[float]] = {name: [] for name in paths}
    for _ in range(args.rounds):
        for name, step in paths.items():
            started = time.perf_counter()
            step()
            times[name].append(time.perf_counter() - started)
    pairs = args.queries * args.negatives
    rows = []
    baselines = {'all': statistics.median(times['all: eager fp32']),
                 'aggregation': statistics.median(times['aggregation: eager fp32'])}
    for name, values in times.items():
        median = statistics.median(values)
        mode = name.split(':')[0]
        rows.append(f'| {name} | {median * 1e3:.0f} | {pairs / median:.1f} | {baselines[mode] / median:.2f}x |')
    command = command_line(__file__, argv)
    table = '\n'.join(['| path | ms / step | (query, negative) pairs / s | vs eager |', '| --- | --- | --- | --- |',
                       *rows])
    machine = machine_header(cpu_model(), isa_flags(), f'{os.cpu_count()} vCPUs')
    text = (f'# Training throughput\n\n{machine}\n\nCommand: `{command}`\n\n{args.threads} threads, '
            f'{args.size}x{args.size} '
            f'input, {args.queries} queries x (1 positive + {args.negatives} negatives) per step, median of '
            f'{args.rounds} interleaved rounds; bf16 units: {bf16}.\n\n{table}\n')
    write_results(args.output, text, keep_notes=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
