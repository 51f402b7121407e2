"""Failure modes the fusion exists for, shown on simulated traverses with two simple matchers.

A frame-only matcher (downsampled 32x24 intensity frame, zero-mean and unit-norm, cosine
similarity) and an event-only matcher (count image of the events since the previous
frame, same size, square-rooted, zero-mean and unit-norm) localize query traverses
against a daytime reference traverse of the same world (one map place per metre). Both
use FAISS inner-product search and the package's metrics (positives within a radius,
Recall@1). The baseline measured in the same run is a second *daytime* traverse; each
other condition is reported as Recall@1 and as a ratio to that baseline, split by what
the query saw: stopped (car at a standstill), low texture (inside a blank-wall / park
stretch), glare (sunset frames with a saturated patch below the horizon) and the rest.

Expected: the frame matcher loses recall at night (appearance change) and in glare (a
saturated patch), the event matcher at stops (only noise events) and in low texture.
Writes the table and the exact command to ``bench/results/bench_sim_failure_modes.md``.
Not part of the test suite. Example (what produced the committed results)::

    .venv/bin/python bench/bench_sim_failure_modes.py --route-length 600 --jobs 2
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import cv2
import faiss
import numpy as np
from _common import command_line, cpu_kind, machine_header, write_results

from fe_fusion_vpr_ros.evaluation.metrics import positives_within, recall_at_n
from fe_fusion_vpr_ros.events.accumulate import accumulate_counts
from fe_fusion_vpr_ros.sim import TraverseSimulation, get_condition, make_world

RESULTS = Path(__file__).resolve().parent / 'results' / 'bench_sim_failure_modes.md'
SIZE = (32, 24)
WORLD_SEED = 7
#: (name, condition, traverse seed); the first is the map, the second the same-run baseline.
TRAVERSES = (('reference', 'daytime', 1), ('daytime', 'daytime', 2), ('sunset', 'sunset', 3), ('night', 'night', 4))
CATEGORIES = ('all', 'stopped', 'low texture', 'glare', 'other')


def _normalized(values: np.ndarray) -> np.ndarray:
    small = cv2.resize(values.astype(np.float32), SIZE, interpolation=cv2.INTER_AREA).ravel()
    small -= small.mean()
    norm = float(np.linalg.norm(small))
    return small / norm if norm > 0 else small


def describe_traverse(job: tuple[str, int, float]) -> dict[str, np.ndarray]:
    """Frame and event descriptors plus ground truth of every frame of one traverse."""
    condition, traverse_seed, route_length = job
    rows: dict[str, list] = {key: [] for key in ('frame', 'event', 'xy', 's', 'glare', 'stamp')}
    for frame in TraverseSimulation(WORLD_SEED, condition, traverse_seed, route_length=route_length):
        counts = accumulate_counts(frame.events, width=frame.image.shape[1], height=frame.image.shape[0]).sum(axis=0)
        rows['frame'].append(_normalized(frame.image))
        rows['event'].append(_normalized(np.sqrt(counts)))
        rows['xy'].append((frame.x, frame.y))
        rows['s'].append(frame.s)
        rows['glare'].append(float((frame.image[135:] >= 250).mean()))
        rows['stamp'].append(frame.stamp_ns)
    return {key: np.asarray(value) for key, value in rows.items()}


def _map_places(reference: dict[str, np.ndarray]) -> np.ndarray:
    """Indices of the first reference frame past each metre of arc length."""
    metres = np.floor(reference['s']).astype(np.int64)
    return np.flatnonzero(np.diff(metres, prepend=-1) > 0)


def _query_frames(query: dict[str, np.ndarray]) -> np.ndarray:
    return np.arange(0, len(query['s']), 5)  # 5 Hz


def _categories(query: dict[str, np.ndarray], frames: np.ndarray, route_length: float,
                condition: str) -> dict[str, np.ndarray]:
    world = make_world(WORLD_SEED, route_length)
    sun_glare = get_condition(condition).sun_glare > 0
    speed = np.gradient(query['s'], query['stamp'] * 1e-9)[frames]
    stopped = speed < 0.2
    # Low texture: the stretch fills the view (camera inside it, 30 m of it ahead).
    low = world.is_low_texture(query['s'][frames]) & world.is_low_texture(query['s'][frames] + 30.0) & ~stopped
    glare = sun_glare & (query['glare'][frames] > 0.05) & ~stopped & ~low
    other = ~(stopped | low | glare)
    return {'all': np.ones(len(frames), bool), 'stopped': stopped, 'low texture': low, 'glare': glare,
            'other': other}


def evaluate(reference: dict[str, np.ndarray], query: dict[str, np.ndarray], condition: str, route_length: float,
             radius: float) -> dict[str, dict[str, tuple[float, int]]]:
    """Recall@1 per matcher and query category: {matcher: {category: (recall, queries)}}."""
    places = _map_places(reference)
    frames = _query_frames(query)
    positives = positives_within(reference['xy'][places], query['xy'][frames], radius)
    categories = _categories(query, frames, route_length, condition)
    results: dict[str, dict[str, tuple[float, int]]] = {}
    for matcher in ('frame', 'event'):
        index = faiss.IndexFlatIP(reference[matcher].shape[1])
        index.add(np.ascontiguousarray(reference[matcher][places], dtype=np.float32))
        _, top = index.search(np.ascontiguousarray(query[matcher][frames], dtype=np.float32), 1)
        results[matcher] = {}
        for name, mask in categories.items():
            chosen = np.flatnonzero(mask)
            if chosen.size == 0:
                results[matcher][name] = (float('nan'), 0)
                continue
            recall = recall_at_n(top[chosen], [positives[i] for i in chosen], ns=(1,))[1]
            results[matcher][name] = (recall, int(chosen.size))
    return results


def _table(results: dict[str, dict], baseline: dict) -> list[str]:
    lines = ['| query | matcher | ' + ' | '.join(f'R@1 {c}' for c in CATEGORIES) + ' |',
             '|---|---|' + '---|' * len(CATEGORIES)]
    for query, by_matcher in results.items():
        for matcher, by_category in by_matcher.items():
            cells = []
            for category in CATEGORIES:
                recall, count = by_category[category]
                base = baseline[matcher]['all'][0]
                cells.append('n/a (0)' if count == 0 else f'{recall:.2f} ({count}; x{recall / base:.2f})')
            lines.append(f'| {query} | {matcher}-only | ' + ' | '.join(cells) + ' |')
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--route-length', type=float, default=600.0)
    parser.add_argument('--radius', type=float, default=10.0, help='metres for a correct match')
    parser.add_argument('--jobs', type=int, default=2)
    args = parser.parse_args(argv)
    started = time.perf_counter()
    jobs = [(condition, seed, args.route_length) for _, condition, seed in TRAVERSES]
    with ProcessPoolExecutor(args.jobs) as pool:
        described = dict(zip((name for name, _, _ in TRAVERSES), pool.map(describe_traverse, jobs), strict=True))
    reference = described.pop('reference')
    conditions = {name: condition for name, condition, _ in TRAVERSES}
    results = {name: evaluate(reference, query, conditions[name], args.route_length, args.radius)
               for name, query in described.items()}
    baseline = results['daytime']
    elapsed = time.perf_counter() - started
    command = command_line(__file__, argv)
    lines = [
        '# bench_sim_failure_modes', '',
        f'Command: `{command}`', '',
        machine_header(cpu_kind(), f'{platform.python_implementation()} {platform.python_version()}; '
                       f'{elapsed:.0f} s wall (simulation included).'), '',
        f'World seed {WORLD_SEED}, {args.route_length:g} m loop; map = daytime traverse 1, one place per metre; '
        f'queries at 5 Hz; correct within {args.radius:g} m. Cells: Recall@1 (queries; ratio to the same '
        'matcher on the daytime query traverse, the same-run baseline).', '',
        *_table(results, baseline), '',
    ]
    write_results(RESULTS, '\n'.join(lines))
    return 0


if __name__ == '__main__':
    sys.exit(main())
