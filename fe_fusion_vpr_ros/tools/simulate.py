"""``fe-fusion-vpr simulate``: write synthetic multi-condition driving bags.

Example (the default demo set: three traverses of a 600 m loop)::

    fe-fusion-vpr simulate --out data/sim --conditions daytime,sunset,night --route-length 600

Each condition is driven once, by default with traverse seeds 1, 2, 3, ... so every
traverse has its own speed profile, stops, lane offset and heading jitter; pass
``--traverse-seeds`` (one per condition) to choose them. Traverses run in parallel
processes (``--jobs``); the output depends only on the seeds, never on the job count.
Writes one bag and one ``.manifest.json`` per traverse, and ``simulation.json`` listing
them all.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import queue
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from fe_fusion_vpr_ros.atomic import atomic_write_text
from fe_fusion_vpr_ros.bag.writer import BAG_FORMATS, bag_format
from fe_fusion_vpr_ros.sim.conditions import CONDITIONS, parse_conditions
from fe_fusion_vpr_ros.sim.errors import SimulationError
from fe_fusion_vpr_ros.sim.traverse import SimulationConfig, TraverseSimulation
from fe_fusion_vpr_ros.sim.world import MIN_ROUTE_LENGTH_M
from fe_fusion_vpr_ros.sim.writer import EVENT_ENCODINGS, TraverseRecord, bag_name, write_traverse_bag

__all__ = ['main', 'parse_traverse_seeds']

_PROGRESS_EVERY = 10


def parse_traverse_seeds(text: str | None, count: int) -> tuple[int, ...]:
    """One traverse seed per condition: ``'1,2,3'``, or 1..count when ``text`` is None."""
    if text is None:
        return tuple(range(1, count + 1))
    try:
        seeds = tuple(int(part) for part in text.split(',') if part.strip())
    except ValueError as err:
        msg = f'--traverse-seeds {text!r} must be comma-separated integers'
        raise SimulationError(msg) from err
    if len(seeds) != count:
        msg = f'--traverse-seeds gives {len(seeds)} seeds for {count} conditions; give one per condition'
        raise SimulationError(msg)
    return seeds


@dataclass(frozen=True)
class _Job:
    """One traverse to simulate and write (picklable for worker processes)."""

    world_seed: int
    condition: str
    traverse_seed: int
    route_length: float
    duration_s: float | None
    out: str
    format: str
    event_encoding: str
    overwrite: bool

    def simulation(self) -> TraverseSimulation:
        return TraverseSimulation(self.world_seed, self.condition, self.traverse_seed, route_length=self.route_length,
                                  config=SimulationConfig(duration_s=self.duration_s))


def _run_one(job: _Job, progress: Any) -> TraverseRecord:
    """Simulate and write one traverse (runs in a worker process)."""
    simulation = job.simulation()
    done = [0]

    def tick(frame: Any) -> None:
        done[0] += 1
        if done[0] % _PROGRESS_EVERY == 0:
            progress.put(_PROGRESS_EVERY)

    record = write_traverse_bag(simulation, job.out, fmt=job.format, event_encoding=job.event_encoding,
                                overwrite=job.overwrite, on_frame=tick)
    progress.put(done[0] % _PROGRESS_EVERY)
    return record


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='fe-fusion-vpr simulate', description=__doc__.split('\n\n')[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--out', required=True, type=Path, help='output directory')
    parser.add_argument('--conditions', default='daytime,sunset,night',
                        help=f'comma-separated presets from {", ".join(sorted(CONDITIONS))}')
    parser.add_argument('--route-length', type=float, default=1000.0, help='closed route length in metres')
    parser.add_argument('--seed', type=int, default=7, help='world seed')
    parser.add_argument('--traverse-seeds', default=None, help='one integer per condition (default 1,2,...)')
    parser.add_argument('--format', default='mcap', choices=sorted(BAG_FORMATS), help='bag format')
    parser.add_argument('--event-encoding', default='dvs', choices=sorted(EVENT_ENCODINGS),
                        help='dvs_msgs/EventArray (dvs) or event_camera_msgs/EventPacket (evt3)')
    parser.add_argument('--duration', type=float, default=None, help='stop each traverse after this many seconds')
    parser.add_argument('--jobs', type=int, default=None,
                        help='parallel processes (default: every traverse at once, up to twice the cores)')
    parser.add_argument('--overwrite', action='store_true', help='replace bags that exist')
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command; returns 0 on success (bad input raises SimulationError)."""
    args = _parser().parse_args(list(argv or []))
    conditions = parse_conditions(args.conditions)
    seeds = parse_traverse_seeds(args.traverse_seeds, len(conditions))
    if not args.route_length >= MIN_ROUTE_LENGTH_M:
        msg = f'--route-length must be at least {MIN_ROUTE_LENGTH_M:g} m, got {args.route_length:g}'
        raise SimulationError(msg)
    if (args.jobs is not None and args.jobs < 1) or (args.duration is not None and args.duration <= 0):
        msg = f'--jobs must be >= 1 and --duration > 0; got {args.jobs} and {args.duration}'
        raise SimulationError(msg)
    bag_format(args.format)
    jobs = [_Job(args.seed, condition.name, seed, args.route_length, args.duration, str(args.out), args.format,
                 args.event_encoding, args.overwrite) for condition, seed in zip(conditions, seeds, strict=True)]
    names = [bag_name(args.seed, job.condition, job.traverse_seed, args.format) for job in jobs]
    if len(set(names)) != len(names):
        msg = f'two traverses would write the same bag ({", ".join(names)}); give distinct --traverse-seeds'
        raise SimulationError(msg)
    existing = [name for name in names if (args.out / name).exists()]
    if existing and not args.overwrite:
        msg = f'bags exist in {args.out}: {", ".join(existing)}; pass --overwrite to replace them'
        raise SimulationError(msg)
    totals = [len(job.simulation()) for job in jobs]
    # All traverses at once by default: with an odd count, one more process than cores
    # keeps every core busy until the end instead of leaving the last traverse alone.
    workers = args.jobs or min(len(jobs), 2 * (os.cpu_count() or 1))
    records = _run_all(jobs, sum(totals), workers)
    index = {'world_seed': args.seed, 'route_length_m': args.route_length, 'duration_limit_s': args.duration,
             'format': args.format,
             'event_encoding': args.event_encoding,
             'traverses': [{'bag': r.bag.name, 'manifest': r.manifest.name, 'condition': job.condition,
                            'traverse_seed': job.traverse_seed, 'frames': r.frames, 'events': r.events,
                            'duration_s': r.duration_s} for r, job in zip(records, jobs, strict=True)]}
    atomic_write_text(args.out / 'simulation.json', json.dumps(index, indent=2) + '\n')
    for record in records:
        print(f'{record.bag}: {record.frames} frames, {record.events} events, {record.gps_fixes} fixes, '
              f'{record.duration_s:.1f} s')
    return 0


def _run_all(jobs: list[_Job], total_frames: int, workers: int) -> list[TraverseRecord]:
    with tqdm(total=total_frames, unit='frame', desc='simulate') as bar:
        if workers == 1 or len(jobs) == 1:
            records = []
            for job in jobs:
                records.append(_run_one(job, _BarQueue(bar)))
            return records
        context = multiprocessing.get_context('spawn')
        with context.Manager() as manager, ProcessPoolExecutor(min(workers, len(jobs)), mp_context=context) as pool:
            progress = manager.Queue()
            futures = [pool.submit(_run_one, job, progress) for job in jobs]
            while not all(future.done() for future in futures):
                try:
                    bar.update(progress.get(timeout=0.5))
                except queue.Empty:
                    continue
            while not progress.empty():
                bar.update(progress.get())
            return [future.result() for future in futures]


class _BarQueue:
    """In-process stand-in for the progress queue: updates the bar directly."""

    def __init__(self, bar: tqdm) -> None:
        self._bar = bar

    def put(self, count: int) -> None:
        self._bar.update(count)
