"""Benchmark: ``fe-fusion-vpr build-map`` throughput (keyframes/s) per inference path, and where the time goes.

A simulated daytime recording (``fe_fusion_vpr_ros.sim``: DAVIS346 frames at 25 Hz,
dvs_msgs/EventArray packets of 1 ms, 10 Hz NavSatFix) is written as a bag once; then
the real command, :func:`fe_fusion_vpr_ros.tools.build_map.main`, maps it at one place per
``--spacing-m`` metres (positions from ``/gps/fix``) with each inference path of
:data:`fe_fusion_vpr_ros.network.OPTIMIZATIONS`, in interleaved rounds, on ``--threads``
threads (torch and FAISS). The fastest round of each path is reported (noise from other
processes on a shared machine only adds time), with its ratio against ``eager`` measured
in the same run.

Where the time goes is measured by wrapping, for the duration of each run, the functions
build-map calls (the command itself is unchanged):

- replay: time inside the :func:`~fe_fusion_vpr_ros.recordings.replay_bag` generator
  (rosbags reading, image and NavSatFix deserialization, event decoding, event frames,
  positions and keyframe selection: every frame of the bag pays it);
- network: :meth:`DescriptorExtractor.__call__` (every keyframe; the first call of each
  batch shape of a traced path also traces it);
- preprocess: the rest of describing (crop/resize/normalize, batching, place rows);
- index add and save: :meth:`PlaceDatabase.add` and :meth:`PlaceDatabase.save`;
- setup: the rest (building the network, opening the bag).

From these the benchmark projects the issue's target: a 10-minute 25 Hz recording mapped
at one place per 5 m in under 2 minutes on 2 cores, at an assumed driving speed
(``--speed-mps``, default 10 m/s): fixed costs + frames x replay per frame + places x
(steady network + preprocess + add) per keyframe. Results and the exact command go to
``bench/results/bench_build_map.md``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import platform
import shutil
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from unittest import mock

import faiss
import numpy as np
import torch
from _common import command_line, cpu_kind, machine_header, write_results

from fe_fusion_vpr_ros.database import PlaceDatabase
from fe_fusion_vpr_ros.network import DEFAULT_MODEL, DescriptorExtractor
from fe_fusion_vpr_ros.network.inference import cpu_has_bf16_units
from fe_fusion_vpr_ros.recordings import mapping
from fe_fusion_vpr_ros.sim import SimulationConfig, TraverseSimulation, write_traverse_bag
from fe_fusion_vpr_ros.tools import build_map

RESULTS = Path(__file__).resolve().parent / 'results' / 'bench_build_map.md'
PATHS = ('eager', 'fp32_frozen', 'bf16_frozen')
TARGET_S = 120.0  # the issue: a 10-minute 25 Hz recording in under 2 minutes
TARGET_RECORDING_S, TARGET_RATE_HZ, TARGET_SPACING_M = 600.0, 25.0, 5.0


@dataclass(frozen=True)
class Recording:
    """The simulated bag and what the simulation says about it."""

    bag: Path
    frames: int
    events: int
    duration_s: float
    distance_m: float


@dataclass
class Run:
    """Timings of one build-map run (seconds)."""

    path: str
    wall: float = 0.0
    places: int = 0
    parts: dict[str, float] = field(default_factory=lambda: defaultdict(float))
    network_calls: list[tuple[int, float]] = field(default_factory=list)  # (batch, seconds)

    @property
    def setup(self) -> float:
        return self.wall - sum(self.parts.values())

    def steady_network(self) -> float:
        """Seconds per keyframe of the network, first call of each batch shape (tracing) left out."""
        seen, timed, keyframes = set(), 0.0, 0
        for batch, seconds in self.network_calls:
            if batch in seen:
                timed, keyframes = timed + seconds, keyframes + batch
            seen.add(batch)
        if not keyframes:  # one call per shape only: nothing untraced to time
            return self.parts['network'] / max(self.places, 1)
        return timed / keyframes

    def tracing(self) -> float:
        """Network time above the steady rate: the one-off cost of the first call per shape."""
        return max(0.0, self.parts['network'] - self.steady_network() * self.places)


def _simulate(folder: Path, duration_s: float, fmt: str) -> Recording:
    positions: list[tuple[float, float, float]] = []
    simulation = TraverseSimulation(7, 'daytime', 1, route_length=2000.0,
                                    config=SimulationConfig(frame_rate_hz=TARGET_RATE_HZ, duration_s=duration_s))
    record = write_traverse_bag(simulation, folder, fmt=fmt, on_frame=lambda f: positions.append((f.x, f.y, f.z)))
    distance = float(np.linalg.norm(np.diff(np.asarray(positions), axis=0), axis=1).sum())
    return Recording(record.bag, record.frames, record.events, record.duration_s, distance)


def _timed_iterator(iterator: Iterator[Any], parts: dict[str, float], key: str) -> Iterator[Any]:
    """``iterator``, with the time spent producing each item added to ``parts[key]``."""
    while True:
        started = time.perf_counter()
        try:
            item = next(iterator)
        except StopIteration:
            parts[key] += time.perf_counter() - started
            return
        parts[key] += time.perf_counter() - started
        yield item


@contextlib.contextmanager
def _instrumented(run: Run) -> Iterator[None]:
    """Wrap what build-map calls so that each part's time lands in ``run``."""
    parts = run.parts
    replay, describe = mapping.replay_bag, build_map.describe_recording
    network, add, save = DescriptorExtractor.__call__, PlaceDatabase.add, PlaceDatabase.save

    def timed(function: Callable[..., Any], key: str) -> Callable[..., Any]:
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            started = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                parts[key] += time.perf_counter() - started
        return wrapper

    def timed_network(self: DescriptorExtractor, frame: Any, events: Any) -> torch.Tensor:
        started = time.perf_counter()
        result = network(self, frame, events)
        seconds = time.perf_counter() - started
        parts['network'] += seconds
        run.network_calls.append((int(result.shape[0]), seconds))
        return result

    def timed_replay(*args: Any, **kwargs: Any) -> Iterator[Any]:
        return _timed_iterator(replay(*args, **kwargs), parts, 'replay')

    with (mock.patch.object(mapping, 'replay_bag', timed_replay),
          mock.patch.object(build_map, 'describe_recording', timed(describe, 'describe')),
          mock.patch.object(DescriptorExtractor, '__call__', timed_network),
          mock.patch.object(PlaceDatabase, 'add', timed(add, 'index add')),
          mock.patch.object(PlaceDatabase, 'save', timed(save, 'save'))):
        yield
    # describe holds replay and network: keep only what is neither (preprocess, batching, rows).
    parts['preprocess'] = parts.pop('describe') - parts['replay'] - parts['network']


def _build_map(recording: Recording, out: Path, path: str, args: argparse.Namespace) -> Run:
    run = Run(path)
    shutil.rmtree(out, ignore_errors=True)
    argv = [str(recording.bag), '--out', str(out), '--spacing-m', str(args.spacing_m), '--position-topic', '/gps/fix',
            '--optimization', path, '--batch-size', str(args.batch_size), '--model', args.model]
    log = io.StringIO()
    with _instrumented(run), contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
        started = time.perf_counter()
        build_map.main(argv)
        run.wall = time.perf_counter() - started
    run.places = len(PlaceDatabase.load(out, model_fingerprint=None, dimension=None))
    return run


def _projection(run: Run, recording: Recording, speed_mps: float) -> tuple[int, int, float]:
    """(frames, places, seconds) of the target recording at ``speed_mps``, from this run's rates."""
    frames = round(TARGET_RECORDING_S * TARGET_RATE_HZ)
    places = round(TARGET_RECORDING_S * speed_mps / TARGET_SPACING_M)
    per_frame = run.parts['replay'] / recording.frames
    per_place = run.steady_network() + (run.parts['preprocess'] + run.parts['index add']) / run.places
    fixed = run.setup + run.tracing() + run.parts['save']
    return frames, places, fixed + frames * per_frame + places * per_place


def _report(args: argparse.Namespace, command: str, recording: Recording, best: dict[str, Run],
            load: tuple[float, float]) -> str:
    baseline = best['eager']
    lines = [
        '# bench_build_map: build-map throughput per inference path', '',
        f'Command: `{command}`', '',
        machine_header(cpu_kind(), f'{os.cpu_count()} CPUs', f'torch {torch.__version__}',
                       f'{args.threads} threads (torch and FAISS)',
                       f'bf16 units (AMX/AVX512-BF16): {cpu_has_bf16_units()}',
                       f'Python {platform.python_version()}; load average {load[0]:.1f} before, {load[1]:.1f} after.'),
        '',
        f'Recording: simulated daytime traverse, {args.format} bag, {recording.duration_s:.1f} s, {recording.frames} '
        f'frames at {TARGET_RATE_HZ:g} Hz (DAVIS346), {recording.events / recording.frames:,.0f} events per frame, '
        f'{recording.distance_m:.0f} m driven ({recording.distance_m / recording.duration_s:.1f} m/s average). '
        f'Mapped with `--spacing-m {args.spacing_m:g} --position-topic /gps/fix --batch-size {args.batch_size}`, '
        f'network `{args.model}` (input 256x256 by default); exact index. Fastest of {args.rounds} interleaved '
        'rounds per path. Baseline: eager.', '',
        '| path | places | wall s | keyframes/s | vs eager | steady keyframes/s | vs eager |',
        '|---|---|---|---|---|---|---|',
    ]

    def steady_rate(run: Run) -> float:
        per_place = run.steady_network() + (run.parts['preprocess'] + run.parts['index add']) / run.places
        return 1.0 / (per_place + run.parts['replay'] / run.places)

    for name, run in best.items():
        rate, steady = run.places / run.wall, steady_rate(run)
        lines.append(f'| {name} | {run.places} | {run.wall:.1f} | {rate:.2f} | '
                     f'{rate / (baseline.places / baseline.wall):.2f}x | {steady:.2f} | '
                     f'{steady / steady_rate(baseline):.2f}x |')
    lines += ['', 'steady: without the one-off costs (setup, first network call per batch shape, save), i.e. the '
              'rate a long recording approaches at this keyframe density.', '',
              '## Where the time goes (seconds, same runs)', '',
              '| path | replay (bag read + decode + events/frames) | network | of which first calls | preprocess | '
              'index add | save | setup |', '|---|---|---|---|---|---|---|---|']
    for name, run in best.items():
        parts = run.parts
        lines.append(f'| {name} | {parts["replay"]:.2f} ({parts["replay"] / recording.frames * 1e3:.1f} ms/frame) | '
                     f'{parts["network"]:.2f} ({run.steady_network() * 1e3:.0f} ms/keyframe steady) | '
                     f'{run.tracing():.2f} | {parts["preprocess"]:.2f} | {parts["index add"]:.3f} | '
                     f'{parts["save"]:.2f} | {run.setup:.2f} |')
    lines += ['', 'first calls: network time above the steady rate, i.e. the first call of each batch shape '
              '(tracing and freezing on the traced paths, oneDNN warm-up on eager); build-map meets two shapes, '
              'its batch size and the last partial batch.']
    frames, places, _ = _projection(baseline, recording, args.speed_mps)
    lines += ['', f'## Target: a {TARGET_RECORDING_S / 60:g}-minute {TARGET_RATE_HZ:g} Hz recording, one place per '
              f'{TARGET_SPACING_M:g} m, under {TARGET_S:g} s on 2 cores', '',
              f'Assumed speed {args.speed_mps:g} m/s: {frames} frames to replay, {places} places to describe. '
              'Projection = setup + tracing + save + frames x replay per frame + places x (steady network + '
              'preprocess + index add) per place, from the runs above.', '',
              '| path | replay s | network + preprocess + add + one-off s | projected s | target met |',
              '|---|---|---|---|---|']
    for name, run in best.items():
        frames, places, seconds = _projection(run, recording, args.speed_mps)
        replay = frames * run.parts['replay'] / recording.frames
        lines.append(f'| {name} | {replay:.0f} | {seconds - replay:.0f} | {seconds:.0f} | '
                     f'{"yes" if seconds < TARGET_S else "no"} |')
    return '\n'.join(lines) + '\n'


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--duration-s', type=float, default=24.0, help='length of the simulated recording')
    parser.add_argument('--spacing-m', type=float, default=TARGET_SPACING_M, help='one place per this many metres')
    parser.add_argument('--batch-size', type=int, default=8, help="build-map's --batch-size")
    parser.add_argument('--rounds', type=int, default=3, help='interleaved rounds (every path once per round)')
    parser.add_argument('--threads', type=int, default=2, help='torch and FAISS threads')
    parser.add_argument('--model', default=DEFAULT_MODEL, help='model variant or YAML (default: the full network)')
    parser.add_argument('--format', default='mcap', choices=('mcap', 'sqlite3', 'ros1'), help='bag format')
    parser.add_argument('--speed-mps', type=float, default=10.0, help='assumed speed of the target recording')
    args = parser.parse_args(argv)
    command = command_line(__file__, argv)
    torch.set_num_threads(args.threads)
    faiss.omp_set_num_threads(args.threads)
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix='bench_build_map_') as folder:
        recording = _simulate(Path(folder), args.duration_s, args.format)
        runs: dict[str, list[Run]] = {name: [] for name in PATHS}
        for _ in range(args.rounds):  # interleaved: load changes hit every path alike
            for name in PATHS:
                runs[name].append(_build_map(recording, Path(folder) / 'map', name, args))
                print(f'{name}: {runs[name][-1].places} places in {runs[name][-1].wall:.1f} s', flush=True)
    best = {name: min(values, key=lambda run: run.wall) for name, values in runs.items()}
    write_results(RESULTS, _report(args, command, recording, best, (load_before, os.getloadavg()[0])))
    return 0


if __name__ == '__main__':
    sys.exit(main())
