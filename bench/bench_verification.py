"""Benchmark: geometric verification of retrieved places on the synthetic world.

A daytime traverse is the map (one place per ``--map-spacing`` metres of arc length);
sunset and night traverses of the same world are the queries (every ``--query-stride``-th
camera frame). Each query's top-5 candidates come from the exact search of the default
network (``fe_fusion``, untrained: seeded random weights) over the map, as
``LoopClosurePipeline.process`` finds them. Every candidate is then verified
(:func:`fe_fusion_vpr_ros.verification.verify`, essential matrix with the simulator's
intrinsics from its manifest block; and without intrinsics, the fundamental fallback).

Reported per query condition, a match being correct within ``--radius`` metres
(:func:`fe_fusion_vpr_ros.evaluation.metrics.precision_recall`, threshold swept over the
score):

- *retrieval*: top-1 by cosine similarity (the node today);
- *verified, drop*: the best-ranked candidate that verifies, scored by its similarity
  (queries without a verified candidate accept nothing);
- *verified, re-ranked*: the verified candidate with the most inliers, scored by inliers.

Columns: R0 = the largest recall at which retrieval alone still has 100 % precision;
precision of each row at recall R0 (the best precision at any recall >= R0, "n/a" when
the row never reaches R0); recall at 100 % precision; F1-max. Then the inlier counts of
all verified pairs split by ground truth (correct, 10-50 m, > 50 m), which is where the
default ``min_inliers`` comes from, a sweep over ``min_inliers``, and the latency added per
keyframe: query feature extraction plus verification of its k = 5 candidates, with
OpenCV on ``--threads`` threads, serial over candidates (what the pipeline would run).

Results and the command go to ``bench/results/bench_verification.md``. Not part of the
test suite. Example (what produced the committed results)::

    .venv/bin/python bench/bench_verification.py
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from unittest import mock

import cv2
import numpy as np
import torch
from _common import command_line, cpu_kind, machine_header, write_results

from fe_fusion_vpr_ros.database import Place, PlaceDatabase
from fe_fusion_vpr_ros.evaluation.metrics import positives_within, precision_recall
from fe_fusion_vpr_ros.events import EventFrame, accumulate_counts
from fe_fusion_vpr_ros.pipeline import Keyframe, PipelineConfig, build_extractor, network_inputs
from fe_fusion_vpr_ros.sim import CameraModel, TraverseSimulation
from fe_fusion_vpr_ros.verification import (
    MIN_INLIERS,
    CameraIntrinsics,
    PlaceFeatures,
    Verification,
    extract_features,
    geometry,
    verify,
)

RESULTS = Path(__file__).resolve().parent / 'results' / 'bench_verification.md'
WORLD_SEED = 7
#: (name, condition, traverse seed); the first is the map.
TRAVERSES = (('map', 'daytime', 1), ('sunset', 'sunset', 3), ('night', 'night', 4))
K = 5
SWEEP = (15, 20, 25, 30, 40, 60)
REPEATS = 3  # timings per keyframe
LOOSE = 10  # min_inliers of the run that records every candidate's inliers (the sweep starts above it)
SOURCES = {
    'network': 'the untrained default network (fe_fusion, seed 0, 32768-d)',
    'event image': 'the event-only matcher of bench_sim_failure_modes (sqrt event counts at 32x24, cosine)',
}


def simulate(job: tuple) -> dict[str, np.ndarray]:
    """Selected frames of one traverse: gray (uint8), ON/OFF counts (uint16) and ground truth.

    ``job``: (condition, traverse seed, route length, spacing, stride[, world seed]); the
    world is :data:`WORLD_SEED` unless given.
    """
    condition, seed, route_length, spacing, stride, *world = job
    world_seed = world[0] if world else WORLD_SEED
    rows: dict[str, list] = {key: [] for key in ('gray', 'counts', 'xy', 'heading', 's', 'lateral', 'yaw', 'stamp',
                                                 'start')}
    next_s, previous = 0.0, None
    for frame in TraverseSimulation(world_seed, condition, seed, route_length=route_length):
        chosen = frame.s >= next_s if spacing > 0 else frame.index % stride == 0
        if chosen and previous is not None:
            next_s = frame.s + spacing
            counts = accumulate_counts(frame.events, width=frame.image.shape[1], height=frame.image.shape[0])
            rows['gray'].append(frame.image)
            rows['counts'].append(np.minimum(counts, 65535).astype(np.uint16))
            rows['xy'].append((frame.x, frame.y))
            rows['heading'].append(frame.heading)
            rows['s'].append(frame.s)
            rows['lateral'].append(frame.lateral)
            rows['yaw'].append(frame.yaw)
            rows['stamp'].append(frame.stamp_ns)
            rows['start'].append(previous)
        previous = frame.stamp_ns
    return {key: np.asarray(value) for key, value in rows.items()}


def add_world_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of the simulated world, map and queries that the benchmarks built on this one share."""
    parser.add_argument('--route-length', type=float, default=400.0)
    parser.add_argument('--map-spacing', type=float, default=2.0, help='metres between map places')
    parser.add_argument('--query-stride', type=int, default=10, help='every n-th camera frame is a query')
    parser.add_argument('--radius', type=float, default=10.0, help='metres for a correct match')
    parser.add_argument('--jobs', type=int, default=2, help='simulation processes')


def simulate_all(traverses: Sequence[tuple], args: argparse.Namespace) -> dict[str, dict[str, np.ndarray]]:
    """:func:`simulate` of each (name, condition, traverse seed[, world seed]), by name, in ``args.jobs`` processes.

    The one named ``map`` is sampled every ``args.map_spacing`` metres, the others every
    ``args.query_stride``-th frame.
    """
    jobs = [(condition, seed, args.route_length, args.map_spacing if name == 'map' else 0.0, args.query_stride,
             *world) for name, condition, seed, *world in traverses]
    with ProcessPoolExecutor(args.jobs) as pool:
        return dict(zip((name for name, *_ in traverses), pool.map(simulate, jobs), strict=True))


def build_map(reference: dict[str, np.ndarray], extractor) -> tuple[PlaceDatabase, np.ndarray, list[PlaceFeatures]]:
    """The map of the ``map`` traverse: its exact database of network descriptors, event-image descriptors, features."""
    map_keyframes = traverse_keyframes(reference)
    database = PlaceDatabase.create(extractor.descriptor_dim, extractor.fingerprint, 'exact')
    database.add(network_descriptors(extractor, map_keyframes), [Place(stamp_ns=k.stamp_ns) for k in map_keyframes])
    map_features = [extract_features(k.gray, k.event_frame.counts) for k in map_keyframes]
    return database, event_descriptors(map_keyframes), map_features


def traverse_keyframes(traverse: dict[str, np.ndarray]) -> list[Keyframe]:
    out = []
    for gray, counts, stamp, start in zip(traverse['gray'], traverse['counts'], traverse['stamp'], traverse['start'],
                                          strict=True):
        counts32 = counts.astype(np.int32)
        event_frame = EventFrame(stamp_ns=int(stamp), start_ns=int(start), counts=counts32,
                                 event_count=int(counts32.sum()), empty=not counts32.any(), complete=True,
                                 clipped=False)
        out.append(Keyframe(int(stamp), gray.astype(np.float32) / 255.0, event_frame))
    return out


def event_descriptors(keyframes: list[Keyframe]) -> np.ndarray:
    """The event-only matcher of bench_sim_failure_modes: sqrt counts at 32x24, zero-mean, unit-norm."""
    rows = []
    for keyframe in keyframes:
        image = np.sqrt(keyframe.event_frame.counts.sum(axis=0).astype(np.float32))
        small = cv2.resize(image, (32, 24), interpolation=cv2.INTER_AREA).ravel()
        small -= small.mean()
        rows.append(small / max(float(np.linalg.norm(small)), 1e-12))
    return np.asarray(rows, dtype=np.float32)


def top_k(map_descriptors: np.ndarray, query_descriptors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact inner-product top-K: (Q, K) ids and similarities."""
    similarity = query_descriptors @ map_descriptors.T
    ids = np.argsort(-similarity, axis=1, kind='stable')[:, :K]
    return ids, np.take_along_axis(similarity, ids, axis=1).astype(np.float64)


NETWORK_SECONDS = [0.0]  # time spent in the network, for the report


def network_descriptors(extractor, keyframes: list[Keyframe]) -> np.ndarray:
    begin = time.perf_counter()
    rows = [extractor(frame, events).numpy() for _, frame, events in network_inputs(keyframes, extractor.config)]
    NETWORK_SECONDS[0] += time.perf_counter() - begin
    return np.concatenate(rows)


def _precision_at(curve, recall: float) -> float:
    """Best precision at any recall >= ``recall`` (NaN when the curve never gets there)."""
    reach = curve.recall >= recall - 1e-12
    return float(curve.precision[reach].max()) if reach.any() else float('nan')


def _recall_at_full_precision(curve) -> float:
    full = curve.precision >= 1.0 - 1e-12
    return float(curve.recall[full].max()) if full.any() else 0.0


def _percentiles(values: list[float]) -> str:
    if not values:
        return 'n/a | n/a | n/a'
    p50, p90 = np.percentile(values, [50, 90])
    return f'{p50:.2f} | {p90:.2f} | {max(values):.2f}'


def _fmt(value: float) -> str:
    return 'n/a' if not np.isfinite(value) else f'{value:.2f}'


def _verify_all(queries: list[PlaceFeatures], places: list[PlaceFeatures], candidates: np.ndarray,
                intrinsics: CameraIntrinsics | None, min_inliers: int) -> tuple[np.ndarray, list[list[Verification]]]:
    """(Q, K) inlier counts of verified candidates (0 where a candidate does not verify), and the results."""
    out = np.zeros(candidates.shape, dtype=np.int64)
    results = []
    for q, row in enumerate(candidates):
        results.append([verify(queries[q], places[place], intrinsics=intrinsics, min_inliers=min_inliers)
                        for place in row])
        out[q] = [result.inliers if result.verified else 0 for result in results[-1]]
    return out, results


def _pose_errors(results: list[list[Verification]], ids: np.ndarray, query: dict[str, np.ndarray],
                 reference: dict[str, np.ndarray], route_length: float) -> tuple[list[float], list[float]]:
    """Yaw errors (deg) of verified candidates, and translation-direction errors (deg) where the baseline is >= 2 m.

    Ground truth in the route frame, which is what the renderer draws (a locally straight
    corridor): rotation = yaw difference, displacement = (arc length, lateral) difference.
    """
    yaw_errors, direction_errors = [], []
    for q, row in enumerate(results):
        for r, result in enumerate(row):
            if not result.verified or result.rotation is None:
                continue
            place = ids[q, r]
            true_yaw = reference['yaw'][place] - query['yaw'][q]
            yaw_errors.append(abs(np.degrees(np.angle(np.exp(1j * (result.yaw_rad - true_yaw))))))
            ahead = (reference['s'][place] - query['s'][q] + route_length / 2) % route_length - route_length / 2
            left = reference['lateral'][place] - query['lateral'][q]
            if result.translation is None or np.hypot(ahead, left) < 2.0:
                continue  # method 'rotation': no translation
            yaw_q = query['yaw'][q]
            forward = ahead * np.cos(yaw_q) + left * np.sin(yaw_q)
            leftward = -ahead * np.sin(yaw_q) + left * np.cos(yaw_q)
            truth = np.array([-leftward, 0.0, forward]) / np.hypot(forward, leftward)
            cosine = float(np.clip(np.dot(truth, result.translation), -1.0, 1.0))
            direction_errors.append(float(np.degrees(np.arccos(cosine))))
    return yaw_errors, direction_errors


def _curves(ids: np.ndarray, sims: np.ndarray, inliers: np.ndarray, positives: list[np.ndarray]) -> dict:
    """The three PR curves of the module docstring."""
    rows = np.arange(len(ids))
    verified = inliers > 0
    first = np.where(verified.any(axis=1), np.argmax(verified, axis=1), -1)
    drop_ids = np.where(first >= 0, ids[rows, np.maximum(first, 0)], -1)
    drop_scores = np.where(first >= 0, sims[rows, np.maximum(first, 0)], -np.inf)
    best = np.argmax(inliers, axis=1)
    rerank_ids = np.where(verified.any(axis=1), ids[rows, best], -1)
    rerank_scores = np.where(verified.any(axis=1), inliers[rows, best], -np.inf)
    return {
        'retrieval (top-1 similarity)': precision_recall(ids[:, 0], sims[:, 0], positives),
        'verified, drop (similarity)': precision_recall(drop_ids, drop_scores, positives),
        'verified, re-ranked (inliers)': precision_recall(rerank_ids, rerank_scores, positives),
    }


def _opencv_two_nearest(query: np.ndarray, place: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The latency baseline: the two nearest place descriptors by ``cv2.batchDistance`` (the matcher before FAISS)."""
    return cv2.batchDistance(query, place, dtype=cv2.CV_32S, normType=cv2.NORM_HAMMING, K=2)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    add_world_arguments(parser)
    parser.add_argument('--min-inliers', type=int, default=MIN_INLIERS)
    parser.add_argument('--threads', type=int, default=2, help='OpenCV threads (the measured verification)')
    parser.add_argument('--network-threads', type=int, default=1,
                        help='torch threads for the retrieval descriptors (not timed; more spin on busy cores)')
    args = parser.parse_args(argv)
    started = time.perf_counter()
    load_before = os.getloadavg()[0]
    cv2.setNumThreads(args.threads)
    torch.set_num_threads(args.network_threads)
    traverses = simulate_all(TRAVERSES, args)
    simulated = time.perf_counter() - started
    intrinsics = CameraIntrinsics.from_manifest({'camera': CameraModel().intrinsics()})

    extractor = build_extractor(PipelineConfig(torch_threads=args.network_threads))
    reference = traverses['map']
    database, map_events, map_features = build_map(reference, extractor)
    map_bytes = np.mean([f.nbytes for f in map_features])

    sections: list[str] = []
    inlier_rows: list[str] = []
    sweep_rows: list[str] = []
    latency_rows: list[str] = []
    pose_rows: list[str] = []
    for name, condition, seed in TRAVERSES[1:]:
        traverse = traverses[name]
        keyframes = traverse_keyframes(traverse)
        found = database.search(network_descriptors(extractor, keyframes), K)
        sources = {
            'network': (np.stack([f.ids for f in found]),
                        np.stack([f.similarities for f in found]).astype(np.float64)),
            'event image': top_k(map_events, event_descriptors(keyframes)),
        }
        positives = positives_within(reference['xy'], traverse['xy'], args.radius)
        # Added latency per keyframe: the query's features, then its k candidates, as the pipeline would;
        # the baseline in the same run: the same with OpenCV's batchDistance for the descriptor matching.
        timed = {}
        for matcher, two_nearest in (('faiss', geometry._two_nearest), ('opencv', _opencv_two_nearest)):
            latencies, queries = [], []
            with mock.patch.object(geometry, '_two_nearest', two_nearest):
                for keyframe, row in zip(keyframes, sources['network'][0], strict=True):
                    repeats = []
                    for _ in range(REPEATS):
                        begin = time.perf_counter()
                        query = extract_features(keyframe.gray, keyframe.event_frame.counts)
                        for place in row:
                            verify(query, map_features[place], intrinsics=intrinsics, min_inliers=args.min_inliers)
                        repeats.append(time.perf_counter() - begin)
                    latencies.append(repeats)
                    queries.append(query)
            timed[matcher] = np.asarray(latencies)[:, 0] * 1e3, np.asarray(latencies).min(axis=1) * 1e3
        (first, best), baseline = timed['faiss'], timed['opencv'][1]
        latency_rows.append(f'| {name} | {len(first)} | {np.percentile(first, 50):.1f} | '
                            f'{np.percentile(first, 90):.1f} | {first.max():.1f} | {np.percentile(best, 50):.1f} | '
                            f'{np.percentile(best, 90):.1f} | {best.max():.1f} | {np.percentile(baseline, 50):.1f} | '
                            f'{np.percentile(best, 50) / np.percentile(baseline, 50):.2f} | '
                            f'{np.mean([q.intensity_dark for q in queries]):.2f} |')
        for source, (ids, sims) in sources.items():
            calibrated, results = _verify_all(queries, map_features, ids, intrinsics, args.min_inliers)
            uncalibrated, _ = _verify_all(queries, map_features, ids, None, args.min_inliers)
            yaw_errors, direction_errors = _pose_errors(results, ids, traverse, reference, args.route_length)
            rotation_only = sum(r.method == 'rotation' for row in results for r in row if r.verified)
            pose_rows.append(f'| {name} | {source} | {len(yaw_errors)} | {rotation_only} | '
                             f'{_percentiles(yaw_errors)} | {len(direction_errors)} | '
                             f'{_percentiles(direction_errors)} |')
            fallback = _curves(ids, sims, uncalibrated, positives)['verified, re-ranked (inliers)']
            curves = {**_curves(ids, sims, calibrated, positives),
                      'verified, re-ranked, no intrinsics (fundamental)': fallback}
            r0 = _recall_at_full_precision(curves['retrieval (top-1 similarity)'])
            sections += [f'### {name} queries ({condition}, traverse {seed}; {len(ids)}, of which '
                         f'{sum(p.size > 0 for p in positives)} have a map place within {args.radius:g} m), candidates '
                         f'from the {source}: R0 = {r0:.2f}', '',
                         '| candidates | precision at R0 | recall at 100 % precision | F1-max | recall, all accepted |',
                         '|---|---|---|---|---|']
            for label, curve in curves.items():
                full = _recall_at_full_precision(curve)
                sections.append(f'| {label} | {_fmt(_precision_at(curve, r0))} | {full:.2f} | {curve.f1_max:.2f} | '
                                f'{curve.recall[-1]:.2f} |')
            sections.append('')
            # Inliers of every candidate (loose threshold), split by ground-truth distance.
            loose, _ = _verify_all(queries, map_features, ids, intrinsics, LOOSE)
            distance = np.linalg.norm(traverse['xy'][:, None, :] - reference['xy'][ids], axis=2)
            for label, mask in (('<= radius (correct)', distance <= args.radius),
                                (f'{args.radius:g}-50 m', (distance > args.radius) & (distance <= 50)),
                                ('> 50 m (wrong)', distance > 50)):
                values = loose[mask]
                if values.size == 0:
                    continue
                pct = np.percentile(values, [50, 90, 99])
                inlier_rows.append(f'| {name} | {source} | {label} | {values.size} | {pct[0]:.0f} | {pct[1]:.0f} | '
                                   f'{pct[2]:.0f} | {values.max()} | {np.mean(values >= args.min_inliers):.3f} |')
            correct, wrong = distance <= args.radius, distance > 50
            for threshold in SWEEP:
                accepted = loose >= threshold
                sweep_rows.append(f'| {name} | {source} | {threshold} | {int((accepted & correct).sum())} / '
                                  f'{int(correct.sum())} | {int((accepted & wrong).sum())} / {int(wrong.sum())} | '
                                  f'{int((accepted & ~correct & ~wrong).sum())} |')
    elapsed = time.perf_counter() - started
    command = command_line(__file__, argv)
    lines = [
        '# bench_verification', '',
        f'Command: `{command}`', '',
        machine_header(f'{os.cpu_count()} cores', cpu_kind(), f'CPython {platform.python_version()}',
                       f'OpenCV {cv2.__version__} on {args.threads} threads; 1-minute load average '
                       f'{load_before:.1f} at start, {os.getloadavg()[0]:.1f} at the end (the cores are shared, so '
                       f'latencies are upper bounds); {elapsed:.0f} s wall ({simulated:.0f} s simulation, '
                       f'{NETWORK_SECONDS[0]:.0f} s network).'), '',
        f'World seed {WORLD_SEED}, {args.route_length:g} m loop. Map: daytime traverse 1, one place per '
        f'{args.map_spacing:g} m ({len(map_features)} places, {map_bytes / 1024:.1f} KiB of features per place on '
        f'average). Queries: every {args.query_stride}th frame of the sunset and night traverses. '
        f'Candidates: top-{K} of an exact search, from two sources: {SOURCES["network"]}, and '
        f'{SOURCES["event image"]}. Correct within {args.radius:g} m. '
        f'min_inliers = {args.min_inliers}; essential matrix with the manifest intrinsics unless stated.', '',
        *sections,
        f'## Inliers of all top-{K} candidates by ground-truth distance', '',
        f'Essential matrix, counted with min_inliers = {LOOSE} (a pair with fewer matches than that counts 0).', '',
        '| queries | source | candidate | pairs | p50 | p90 | p99 | max | share >= min_inliers |',
        '|---|---|---|---|---|---|---|---|---|',
        *inlier_rows, '',
        '## min_inliers sweep (same pairs)', '',
        '| queries | source | min_inliers | correct accepted | > 50 m accepted | 10-50 m accepted |',
        '|---|---|---|---|---|---|',
        *sweep_rows, '',
        '## Relative pose of the verified candidates (essential; degrees)', '',
        'Against the simulator\'s route-frame ground truth (what the renderer draws: a locally straight street): '
        'yaw error = estimated minus true heading change; direction error = angle between the estimated and the '
        'true unit translation, for baselines of at least 2 m and a translation given (method essential; method '
        'rotation, chosen where the parallax is too small for the essential pose to be trusted, gives none).', '',
        '| queries | source | verified | of them rotation only | yaw err p50 | p90 | max | with translation, '
        'baseline >= 2 m | direction err p50 | p90 | max |', '|---|---|---|---|---|---|---|---|---|---|---|',
        *pose_rows, '',
        f'## Added latency per keyframe (features + k = {K} verifications, serial, OpenCV {args.threads} threads)',
        '', f'First run of each keyframe, and the fastest of {REPEATS} runs (what it costs when no other process '
        'holds the cores).', '',
        'Descriptor matching by FAISS (the package\'s); baseline in the same run: OpenCV batchDistance, the '
        'matcher before it (same matches).', '',
        '| queries | keyframes | p50 ms | p90 ms | max ms | fastest: p50 ms | p90 ms | max ms | '
        'baseline fastest p50 ms | ratio | share of dark frames (event features) |',
        '|---|---|---|---|---|---|---|---|---|---|---|',
        *latency_rows, '',
        '## Reading the tables', '',
        '- R0 is small because the top-1 ranking of either descriptor is wrong early on: the untrained network '
        'retrieves poorly (its R@1 is the "recall, all accepted" of the retrieval row), the event image better. '
        'Verification is what makes a high-precision operating point exist at all: compare the recall at 100 % '
        'precision with and without it.',
        '- "drop" keeps the best-ranked verified candidate; "re-ranked" the one with the most inliers. Queries '
        'without a verified candidate accept nothing, so F1-max falls where verification rejects correct '
        'candidates (night: event features match day and night frames weakly; see the inlier table).',
        '- Accepted candidates 10-50 m away are mostly the same street further ahead or behind (the views '
        'overlap, and the ones inspected had the translation pointing along the street): geometrically right, '
        'but counted wrong at this radius. None more than 50 m away reached min_inliers.',
        '- Latency: one query feature extraction (intensity and event ORB, 500 each) plus k matchings and RANSAC '
        'fits, on a shared machine: the load average above bounds how much of it is waiting for a core.',
        '',
    ]
    write_results(RESULTS, '\n'.join(lines))
    return 0


if __name__ == '__main__':
    sys.exit(main())
