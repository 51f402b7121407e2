"""Simulator speed: generation time of the default demo set, and where the time goes.

End to end, this runs the real command for the demo set (three traverses of a 600 m loop:
daytime, sunset, night; mcap, dvs events) into a temporary directory and times it against
the two-minute target, with the default parallelism (one process per traverse) and, as
the same-run baseline, serially (``--jobs 1``; ``--slice S`` shortens both to S seconds
per traverse). Per component (after warm-up, median of repeats): one
render, one DVS step and one APS frame at cruise speed in a textured street, and the
real-time factor of a whole frame (simulated seconds per CPU second).

The machine is shared with other work while this runs: the 1-minute load average at the
start is reported, and CPU seconds (this process and its workers, from ``getrusage``) are
reported next to wall seconds; CPU seconds / cores is the wall time on an idle machine.
Writes ``bench/results/bench_sim_speed.md``. Not part of the test suite. Example (what produced the committed results)::

    .venv/bin/python bench/bench_sim_speed.py
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import platform
import resource
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from _common import command_line, cpu_kind, machine_header, write_results

from fe_fusion_vpr_ros.sim import SimulationConfig, TraverseSimulation
from fe_fusion_vpr_ros.sim.dvs import DvsSimulator
from fe_fusion_vpr_ros.sim.frames import FrameSensor
from fe_fusion_vpr_ros.sim.lighting import bake
from fe_fusion_vpr_ros.sim.render import Renderer
from fe_fusion_vpr_ros.tools.simulate import main as simulate

RESULTS = Path(__file__).resolve().parent / 'results' / 'bench_sim_speed.md'
DEMO = ['--conditions', 'daytime,sunset,night', '--route-length', '600', '--seed', '7']
TARGET_S = 120.0


def _median_ms(function: Callable[[], object], *, warmup: int, repeats: int) -> float:
    """Median CPU milliseconds of one call (CPU time: the machine is shared, wall time is not ours)."""
    for _ in range(warmup):
        function()
    times = []
    for _ in range(repeats):
        start = time.process_time()
        function()
        times.append(time.process_time() - start)
    return 1e3 * statistics.median(times)


def _cpu_seconds() -> float:
    """CPU seconds used so far by this process and its finished children (the traverse workers)."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def components(repeats: int) -> dict[str, float]:
    """Median cost of each stage at 10 m/s through a textured street (daytime)."""
    sim = TraverseSimulation(7, 'daytime', 1, route_length=600.0, config=SimulationConfig(duration_s=1.0))
    renderer = Renderer(sim.world, bake(sim.world, sim.textures, sim.condition))
    poses = [(20.0 + 0.07 * i, 1.75, 0.002 * np.sin(i / 5)) for i in range(repeats + 10)]
    images = [renderer.render(*pose) for pose in poses]
    state = {'i': 0}

    def render_once() -> None:
        renderer.render(*poses[state['i'] % len(poses)])
        state['i'] += 1

    dvs = DvsSimulator(346, 260, noise_rate_hz=0.1, seed=1)
    dvs.reset(images[0], 0)
    clock = {'t': 0, 'i': 1}

    def dvs_once() -> None:
        clock['t'] += 7_000_000
        dvs.step(images[clock['i'] % len(images)], clock['t'])
        clock['i'] += 1

    sensor = FrameSensor(346, 260, sim.condition, seed=1)
    frames = list(TraverseSimulation(7, 'daytime', 1, route_length=600.0,
                                     config=SimulationConfig(duration_s=0.2)))  # warm the world cache
    del frames
    started = time.process_time()
    count = sum(1 for _ in sim)
    per_frame = (time.process_time() - started) / count
    return {
        'render_ms': _median_ms(render_once, warmup=5, repeats=repeats),
        'dvs_step_ms': _median_ms(dvs_once, warmup=5, repeats=repeats),
        'frame_ms': _median_ms(lambda: sensor.capture([images[0]]), warmup=3, repeats=repeats),
        'traverse_frame_ms': 1e3 * per_frame,
        'real_time_factor': (1 / 25.0) / per_frame,
    }


def _timed_command(arguments: list[str]) -> tuple[float, float]:
    """(wall s, CPU s of all processes) of one ``simulate`` run into a temporary directory."""
    out = Path(tempfile.mkdtemp(prefix='bench_sim_speed-'))
    try:
        started, cpu = time.perf_counter(), _cpu_seconds()
        with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
            status = simulate(['--out', str(out), *arguments])
        elapsed = time.perf_counter() - started
        if status != 0:
            msg = f'simulate {" ".join(arguments)} exited with {status}'
            raise RuntimeError(msg)
        return elapsed, _cpu_seconds() - cpu
    finally:
        shutil.rmtree(out, ignore_errors=True)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--slice', type=float, default=None,
                        help='seconds per traverse for the serial/parallel comparison (default: whole traverses)')
    parser.add_argument('--repeats', type=int, default=40)
    args = parser.parse_args(argv)
    load = os.getloadavg()[0]
    parts = components(args.repeats)
    sliced = [] if args.slice is None else ['--duration', str(args.slice)]
    serial, serial_cpu = _timed_command([*DEMO, *sliced, '--jobs', '1'])
    parallel, parallel_cpu = _timed_command([*DEMO, *sliced])
    demo, demo_cpu = (parallel, parallel_cpu) if args.slice is None else _timed_command(DEMO)
    scope = 'whole traverses' if args.slice is None else f'{args.slice:g} s slices of the 3 traverses'
    cores = os.cpu_count() or 1
    command = command_line(__file__, argv)
    lines = [
        '# bench_sim_speed', '',
        f'Command: `{command}`', '',
        machine_header(f'{cores} cores', cpu_kind(), f'{platform.python_implementation()} '
                       f'{platform.python_version()}; 1-minute load average at start {load:.1f} (shared with other '
                       'jobs, so wall times are upper bounds; CPU seconds are what the simulator itself used).'), '',
        '| measurement | value |', '|---|---|',
        f'| demo set (`fe-fusion-vpr simulate {" ".join(DEMO)}`), wall | {demo:.1f} s '
        f'(target {TARGET_S:.0f} s: x{demo / TARGET_S:.2f} of target) |',
        f'| demo set, CPU seconds (all processes) / {cores} cores = wall on an idle machine | '
        f'{demo_cpu:.1f} s / {cores} = {demo_cpu / cores:.1f} s (x{demo_cpu / cores / TARGET_S:.2f} of target) |',
        f'| {scope}, serial (`--jobs 1`), same-run baseline | {serial:.1f} s wall, {serial_cpu:.1f} s CPU |',
        f'| {scope}, default jobs (one process per traverse) | {parallel:.1f} s wall, {parallel_cpu:.1f} s CPU '
        f'(x{serial / parallel:.2f} faster than serial) |',
        f'| render, one 346x260 radiance image (median CPU of {args.repeats}) | {parts["render_ms"]:.2f} ms |',
        f'| DVS step, one time step at 10 m/s (median CPU) | {parts["dvs_step_ms"]:.2f} ms |',
        f'| APS frame: exposure, noise, gamma (median CPU) | {parts["frame_ms"]:.2f} ms |',
        f'| whole frame in a traverse (renders + events + frame), daytime 1 s, CPU | '
        f'{parts["traverse_frame_ms"]:.1f} ms |',
        f'| real-time factor of one process (simulated s per CPU s) | x{parts["real_time_factor"]:.2f} |', '',
    ]
    write_results(RESULTS, '\n'.join(lines))
    return 0


if __name__ == '__main__':
    sys.exit(main())
