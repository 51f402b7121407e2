"""Benchmark: error of verified relative poses per method and modality, the model of each edge's covariance.

The world, map and queries of ``bench_verification`` (a daytime traverse is the map, one
place per ``--map-spacing`` m; daytime, sunset and night traverses of the same world are
the queries, every ``--query-stride``-th frame). Each query is verified
(:func:`fe_fusion_vpr_ros.verification.verify`, the simulator's intrinsics) against its
``--pairs`` nearest map places within ``--radius`` m: true revisits only, because the
covariance describes a true edge (wrong places are what ``min_inliers`` and consistency
keep out). Each verified pose is taken to the base frame with the default
``camera_to_base`` (:class:`~fe_fusion_vpr_ros.verification.CameraMounting`) and compared
with the simulator's ground truth in the route frame (what the renderer draws, a locally
straight street, level: roll and pitch 0, yaw the heading change, displacement along and
across the street):

- rotation error per base axis: the rotation vector of R_true^T R_est (roll, pitch, yaw);
- translation-direction error: the angle between the estimated and the true unit
  direction, for baselines of at least 2 m (below that the simulator's few-centimetre
  lateral noise dominates the true direction).

Per (method, modality): the sigma of each at ``min_inliers`` (30) inliers under the model
sigma(n) = sigma_30 sqrt(30 / n), estimated as sqrt(mean(err^2 n / 30)) (the maximum
likelihood of that model), and the RMS per inlier bin against what the model predicts for
the bin, which says whether the 1/sqrt(n) scaling holds. Results and the command go to
``bench/results/bench_edge_uncertainty.md``; the sigmas are the table in
``fe_fusion_vpr_ros/verification/uncertainty.py``. Not part of the test suite::

    .venv/bin/python bench/bench_edge_uncertainty.py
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
from _common import command_line, cpu_kind, machine_header, write_results
from bench_verification import WORLD_SEED, add_world_arguments, simulate_all, traverse_keyframes

from fe_fusion_vpr_ros.sim import CameraModel
from fe_fusion_vpr_ros.verification import (
    MIN_INLIERS,
    CameraIntrinsics,
    CameraMounting,
    extract_features,
    quaternion_to_rotation,
    verify,
)

RESULTS = Path(__file__).resolve().parent / 'results' / 'bench_edge_uncertainty.md'
#: (name, condition, traverse seed); the first is the map.
TRAVERSES = (('map', 'daytime', 1), ('daytime', 'daytime', 2), ('sunset', 'sunset', 3), ('night', 'night', 4))
BINS = ((30, 50), (50, 80), (80, 10**9))
MIN_BASELINE_M = 2.0


def _rotation_vector(matrix: np.ndarray) -> np.ndarray:
    vector, _ = cv2.Rodrigues(np.asarray(matrix, dtype=np.float64))
    return vector.ravel()


def _truth(query: dict, q: int, reference: dict, p: int, route_length: float) -> tuple[np.ndarray, np.ndarray, float]:
    """True base rotation (3x3), unit base direction, baseline (m) from query frame q to map place p."""
    yaw = reference['yaw'][p] - query['yaw'][q]
    rotation = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
    ahead = (reference['s'][p] - query['s'][q] + route_length / 2) % route_length - route_length / 2
    left = reference['lateral'][p] - query['lateral'][q]
    yaw_q = query['yaw'][q]
    forward, leftward = ahead * np.cos(yaw_q) + left * np.sin(yaw_q), -ahead * np.sin(yaw_q) + left * np.cos(yaw_q)
    baseline = float(np.hypot(forward, leftward))
    direction = np.array([forward, leftward, 0.0]) / max(baseline, 1e-12)
    return rotation, direction, baseline


def _sigma_30(errors: np.ndarray, inliers: np.ndarray) -> float:
    """sigma at 30 inliers under sigma(n) = sigma_30 sqrt(30 / n): sqrt(mean(err^2 n / 30))."""
    return float(np.sqrt(np.mean(errors ** 2 * inliers / MIN_INLIERS))) if errors.size else float('nan')


def _fmt(value: float) -> str:
    return 'n/a' if not np.isfinite(value) else f'{value:.2f}'


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    add_world_arguments(parser)  # --radius: map places this near are revisits
    parser.add_argument('--pairs', type=int, default=3, help='nearest map places verified per query')
    parser.add_argument('--threads', type=int, default=2, help='OpenCV threads')
    args = parser.parse_args(argv)
    started = time.perf_counter()
    cv2.setNumThreads(args.threads)
    traverses = simulate_all(TRAVERSES, args)
    simulated = time.perf_counter() - started
    intrinsics = CameraIntrinsics.from_manifest({'camera': CameraModel().intrinsics()})
    mounting = CameraMounting()
    reference = traverses['map']
    map_features = [extract_features(k.gray, k.event_frame.counts) for k in traverse_keyframes(reference)]

    records: list[tuple] = []  # (queries, method, modality, inliers, roll, pitch, yaw, direction or nan)
    tried = {}
    for name, _, _ in TRAVERSES[1:]:
        traverse = traverses[name]
        distance = np.linalg.norm(traverse['xy'][:, None, :] - reference['xy'][None, :, :], axis=2)
        tried[name] = [0, 0]
        for q, keyframe in enumerate(traverse_keyframes(traverse)):
            query = extract_features(keyframe.gray, keyframe.event_frame.counts)
            for p in np.argsort(distance[q])[:args.pairs]:
                if distance[q, p] > args.radius:
                    break
                tried[name][0] += 1
                result = verify(query, map_features[p], intrinsics=intrinsics)
                if not result.verified or result.rotation is None:
                    continue
                tried[name][1] += 1
                base_rotation, base_direction = mounting.to_base(result.rotation, result.translation)
                true_rotation, true_direction, baseline = _truth(traverse, q, reference, p, args.route_length)
                error = np.degrees(_rotation_vector(true_rotation.T @ quaternion_to_rotation(base_rotation)))
                direction_error = float('nan')
                if base_direction is not None and baseline >= MIN_BASELINE_M:
                    cosine = float(np.clip(np.dot(true_direction, base_direction), -1.0, 1.0))
                    direction_error = float(np.degrees(np.arccos(cosine)))
                records.append((name, result.method, result.modality, result.inliers, *error, direction_error))

    rows = np.array([r[3:] for r in records], dtype=np.float64).reshape(-1, 5)
    labels = [(r[0], r[1], r[2]) for r in records]
    model_rows, bin_rows, condition_rows = [], [], []
    for method in ('essential', 'rotation'):
        for modality in ('intensity', 'events'):
            mask = np.array([m == method and d == modality for _, m, d in labels], dtype=bool)
            if not mask.any():
                model_rows.append(f'| {method} | {modality} | 0 | n/a | n/a | n/a | n/a | 0 | n/a | n/a |')
                continue
            inliers, errors = rows[mask, 0], np.abs(rows[mask, 1:4])
            directions = rows[mask, 4]
            has_direction = np.isfinite(directions)
            sigmas = [_sigma_30(errors[:, axis], inliers) for axis in range(3)]
            direction_sigma = _sigma_30(directions[has_direction], inliers[has_direction])
            p90 = np.percentile(directions[has_direction], 90) if has_direction.any() else float('nan')
            model_rows.append(f'| {method} | {modality} | {int(mask.sum())} | {int(np.median(inliers))} | '
                              f'{sigmas[0]:.2f} | {sigmas[1]:.2f} | {sigmas[2]:.2f} | {int(has_direction.sum())} | '
                              f'{_fmt(direction_sigma)} | {_fmt(p90)} |')
            for low, high in BINS:
                inside = (inliers >= low) & (inliers < high)
                if not inside.any():
                    continue
                predicted = [s * np.sqrt(MIN_INLIERS / np.mean(inliers[inside])) for s in (sigmas[2], direction_sigma)]
                direction_inside = inside & has_direction
                observed_direction = (float(np.sqrt(np.mean(directions[direction_inside] ** 2)))
                                      if direction_inside.any() else float('nan'))
                bin_rows.append(f'| {method} | {modality} | {low}-{high if high < 10**9 else "max"} | '
                                f'{int(inside.sum())} | {np.sqrt(np.mean(errors[inside, 2] ** 2)):.2f} | '
                                f'{predicted[0]:.2f} | {int(direction_inside.sum())} | {_fmt(observed_direction)} | '
                                f'{_fmt(predicted[1])} |')
    for name, (pairs, verified) in tried.items():
        mask = np.array([n == name for n, _, _ in labels], dtype=bool)
        methods = [m for (n, m, _) in labels if n == name]
        modalities = [d for (n, _, d) in labels if n == name]
        yaw = np.abs(rows[mask, 3]) if mask.any() else np.zeros(0)
        condition_rows.append(f'| {name} | {pairs} | {verified} | {methods.count("rotation")} | '
                              f'{modalities.count("events")} | '
                              f'{_fmt(np.percentile(yaw, 50) if yaw.size else np.nan)} | '
                              f'{_fmt(np.percentile(yaw, 90) if yaw.size else np.nan)} |')
    elapsed = time.perf_counter() - started
    lines = [
        '# bench_edge_uncertainty', '',
        f'Command: `{command_line(__file__, argv)}`', '',
        machine_header(f'{os.cpu_count()} cores', cpu_kind(), f'CPython {platform.python_version()}',
                       f'OpenCV {cv2.__version__}; {elapsed:.0f} s wall ({simulated:.0f} s simulation).'), '',
        f'World seed {WORLD_SEED}, {args.route_length:g} m loop; map: daytime traverse 1, one place per '
        f'{args.map_spacing:g} m; queries: every {args.query_stride}th frame of daytime traverse 2, sunset 3, night '
        f'4, each verified against its {args.pairs} nearest map places within {args.radius:g} m (true revisits). '
        f'min_inliers {MIN_INLIERS}, essential matrix with the manifest intrinsics; base frame through the default '
        'camera_to_base. Errors in degrees.', '',
        '## Per condition', '',
        '| queries | pairs | verified | rotation only | event features | yaw err p50 | p90 |',
        '|---|---|---|---|---|---|---|',
        *condition_rows, '',
        '## The model: sigma at 30 inliers, sigma(n) = sigma_30 sqrt(30 / n)', '',
        'Maximum likelihood under the model: sqrt(mean(err^2 n / 30)), so the RMS error, outliers included.', '',
        '| method | modality | verified | median inliers | roll sigma_30 | pitch sigma_30 | yaw sigma_30 | '
        'with direction (baseline >= 2 m) | direction sigma_30 | direction err p90 |',
        '|---|---|---|---|---|---|---|---|---|---|',
        *model_rows, '',
        '## Does the error fall as 1/sqrt(inliers)? RMS per inlier bin against the model', '',
        '| method | modality | inliers | pairs | yaw RMS | model | with direction | direction RMS | model |',
        '|---|---|---|---|---|---|---|---|---|',
        *bin_rows, '',
    ]
    write_results(RESULTS, '\n'.join(lines), keep_notes=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
