"""Benchmark: precision and recall of verified + consistent loop closures at each ``consistency_frames``.

The world, map and queries of ``bench_verification`` (world 7, the demo's world: a
daytime traverse is the map, one place per ``--map-spacing`` m; its sunset and night
traverses are the queries, every ``--query-stride``-th frame, in driving order), plus a
daytime traverse of another world (``--other-world``) against the same map: a stream in
which every closure is wrong, the failure that consistency is for. Each query's top-5
candidates come from the untrained default network or the event-image matcher (as in
``bench_verification``), are verified (essential matrix, the simulator's intrinsics,
``min_inliers`` 30) and then marked by
:class:`~fe_fusion_vpr_ros.pipeline.consistency.ConsistencyTracker` as the pipeline does
(places of one traverse with their positions, queries with their odometry positions).

Per setting N = 1 (verified alone), 2, 3: the published closures (rows verified and
consistent), their precision (within ``--radius`` m of the query; rows 10-50 m away are
mostly the same street further on, counted wrong here as in bench_verification, and the
count of those over 50 m is given), and the recall: the share of queries with a map
place within the radius that published a correct closure. Results and the command go to
``bench/results/bench_consistency.md``. Not part of the test suite::

    .venv/bin/python bench/bench_consistency.py
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import torch
from _common import command_line, cpu_kind, machine_header, write_results
from bench_verification import (
    WORLD_SEED,
    K,
    add_world_arguments,
    build_map,
    event_descriptors,
    network_descriptors,
    simulate_all,
    top_k,
    traverse_keyframes,
)

from fe_fusion_vpr_ros.pipeline import PipelineConfig, build_extractor
from fe_fusion_vpr_ros.pipeline.consistency import ClosureEnd, ConsistencyTracker
from fe_fusion_vpr_ros.sim import CameraModel
from fe_fusion_vpr_ros.verification import MIN_INLIERS, CameraIntrinsics, extract_features, verify

RESULTS = Path(__file__).resolve().parent / 'results' / 'bench_consistency.md'
SETTINGS = (1, 2, 3)


def _published(verified: np.ndarray, ids: np.ndarray, reference: dict, traverse: dict, frames: int) -> tuple:
    """(Q, K) bool of the rows published as verified + consistent, and the mean update time (us)."""
    tracker = ConsistencyTracker(frames)
    out = np.zeros(verified.shape, dtype=bool)
    spent = 0.0
    for q in range(len(ids)):
        ends = [ClosureEnd('map', int(reference['stamp'][p]), (*map(float, reference['xy'][p]), 0.0))
                if verified[q, r] else None for r, p in enumerate(ids[q])]
        begin = time.perf_counter()
        out[q] = tracker.update(int(traverse['stamp'][q]), (*map(float, traverse['xy'][q]), 0.0), ends)
        spent += time.perf_counter() - begin
    return out, spent / max(len(ids), 1) * 1e6


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    add_world_arguments(parser)
    parser.set_defaults(query_stride=25)  # 1 s of a 25 Hz camera: the node's keyframe_interval_s
    parser.add_argument('--other-world', type=int, default=11, help='world seed of the all-wrong query stream')
    args = parser.parse_args(argv)
    started = time.perf_counter()
    cv2.setNumThreads(2)
    torch.set_num_threads(1)
    streams = (('map', 'daytime', 1, WORLD_SEED), ('sunset', 'sunset', 3, WORLD_SEED),
               ('night', 'night', 4, WORLD_SEED), (f'world {args.other_world} daytime', 'daytime', 5, args.other_world))
    traverses = simulate_all(streams, args)
    simulated = time.perf_counter() - started
    intrinsics = CameraIntrinsics.from_manifest({'camera': CameraModel().intrinsics()})
    extractor = build_extractor(PipelineConfig(torch_threads=1))
    reference = traverses['map']
    database, map_events, map_features = build_map(reference, extractor)

    rows, timings = [], []
    for name, *_ in streams[1:]:
        traverse = traverses[name]
        keyframes = traverse_keyframes(traverse)
        found = database.search(network_descriptors(extractor, keyframes), K)
        sources = {'network': np.stack([f.ids for f in found]),
                   'event image': top_k(map_events, event_descriptors(keyframes))[0]}
        queries = [extract_features(k.gray, k.event_frame.counts) for k in keyframes]
        same_world = not name.startswith('world ')
        distance = np.linalg.norm(traverse['xy'][:, None, :] - reference['xy'][None, :, :], axis=2)
        has_true = (distance <= args.radius).any(axis=1) if same_world else np.zeros(len(keyframes), dtype=bool)
        for source, ids in sources.items():
            verified = np.array([[verify(queries[q], map_features[p], intrinsics=intrinsics).verified for p in row]
                                 for q, row in enumerate(ids)])
            near = np.take_along_axis(distance, ids, axis=1) if same_world else np.full(ids.shape, np.inf)
            for frames in SETTINGS:
                published, micros = _published(verified, ids, reference, traverse, frames)
                timings.append(micros)
                correct = published & (near <= args.radius)
                total = int(published.sum())
                precision = f'{correct.sum() / total:.3f}' if total else 'n/a'
                recall = (f'{(correct.any(axis=1) & has_true).sum() / has_true.sum():.3f}' if has_true.any()
                          else 'n/a')
                rows.append(f'| {name} | {source} | {frames} | {len(ids)} | {total} | {int(correct.sum())} | '
                            f'{int((published & (near > 50)).sum())} | {precision} | {recall} |')
    elapsed = time.perf_counter() - started
    lines = [
        '# bench_consistency', '',
        f'Command: `{command_line(__file__, argv)}`', '',
        machine_header(f'{os.cpu_count()} cores', cpu_kind(), f'CPython {platform.python_version()}',
                       f'OpenCV {cv2.__version__}; {elapsed:.0f} s wall ({simulated:.0f} s simulation).'), '',
        f'World {WORLD_SEED} (the demo\'s), {args.route_length:g} m loop; map: daytime traverse 1, one place per '
        f'{args.map_spacing:g} m; queries every {args.query_stride}th frame (25 Hz camera: '
        f'{args.query_stride / 25:g} s apart) of sunset traverse 3, night traverse 4, and daytime traverse 5 of world '
        f'{args.other_world} (every closure wrong). Top-{K} candidates, verified with min_inliers {MIN_INLIERS}; '
        f'correct within {args.radius:g} m. Published = verified and consistent at consistency_frames N.', '',
        '| queries | candidates | N | queries | published | correct | > 50 m | precision | recall |',
        '|---|---|---|---|---|---|---|---|---|',
        *rows, '',
        f'Consistency costs {np.mean(timings):.0f} us per keyframe on average (k = {K}, pure Python).', '',
    ]
    write_results(RESULTS, '\n'.join(lines), keep_notes=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
