"""Relative-pose accuracy of verification on synthetic two-camera scenes, per method, and its cost.

Each scene (:mod:`fe_fusion_vpr_ros.testing.two_view_scenes`): 400 points at 5-40 m, the
place camera turned by a yaw and moved sideways and forward, ``cv2.projectPoints`` with
Gaussian pixel noise, seeded; the ground truth is the scene's. Over the grid (yaw x lateral
x forward, ``--seeds`` scenes per cell) :func:`~fe_fusion_vpr_ros.verification.verify_matches`
gives the pose; reported per method (essential / rotation): the cells, the rotation error
and the translation-direction error (median, p90, max, degrees).

The rule before issue 20 replaced the essential pose by the pure rotation of the inliers
when the two differed by more than 2 degrees plus the median parallax angle (or the
parallax was below half a pixel). The same run counts the cells where that rule would have
fired on the essential pose found here, and the error of the pure rotation it would have
returned there (the baseline). Then the time per pair: the clean grid, a true place with
60 true matches among 460, a wrong place (460 uniform matches).

Example (what produced the committed results)::

    .venv/bin/python bench/bench_relative_pose.py
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from _common import command_line, cpu_model, machine_header, write_results

from fe_fusion_vpr_ros.testing import two_view_scenes as scenes
from fe_fusion_vpr_ros.verification import MIN_INLIERS, Verification, quaternion_to_rotation, verify_matches

# The old rule is rebuilt from the module's own helpers, so it measures what that code did.
from fe_fusion_vpr_ros.verification.geometry import _angles, _bearings, _kabsch

RESULTS = Path(__file__).resolve().parent / 'results' / 'bench_relative_pose.md'
OLD_AGREEMENT_DEG, OLD_NO_PARALLAX = 2.0, 0.5


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(v) for v in text.split(','))


def _verify(scene: scenes.TwoViewScene) -> Verification:
    return verify_matches(scene.query_points, scene.place_points, intrinsics=scenes.CAMERA, min_inliers=MIN_INLIERS)


def _old_rule(scene: scenes.TwoViewScene, result: Verification) -> float | None:
    """The pure rotation's error where the old rule would have replaced this essential pose by it, else None.

    All the scene's matches are true ones (0.5 px noise, 1 px threshold), so they stand for the inliers.
    """
    query, place = _bearings(scene.query_points, scenes.CAMERA), _bearings(scene.place_points, scenes.CAMERA)
    r_pure = _kabsch(query, place)  # place bearings = R_pq query bearings
    focal = 0.5 * (scenes.CAMERA.fx + scenes.CAMERA.fy)
    parallax_px = float(np.median(_angles(place, query @ r_pure.T))) * focal
    essential = quaternion_to_rotation(result.rotation)  # R_qp
    disagreement = scenes.rotation_error_deg(essential, r_pure.T)
    fired = (parallax_px <= OLD_NO_PARALLAX or
             disagreement > OLD_AGREEMENT_DEG + math.degrees(parallax_px / focal))
    return scenes.rotation_error_deg(r_pure.T, scene.r_qp) if fired else None


def _stats(values: list[float], separator: str = ' | ') -> str:
    """Median, p90 and max of the finite values, two decimals, joined by ``separator`` (table cells)."""
    finite = [v for v in values if math.isfinite(v)]
    if not finite:
        return separator.join('-' * 3)
    return separator.join(f'{v:.2f}' for v in (np.median(finite), np.percentile(finite, 90), max(finite)))


def _timed(pairs: list[scenes.TwoViewScene]) -> tuple[list[float], list[Verification]]:
    _verify(pairs[0])  # warm-up: OpenCV's first call allocates
    seconds, results = [], []
    for scene in pairs:
        started = time.perf_counter()
        results.append(_verify(scene))
        seconds.append(time.perf_counter() - started)
    return seconds, results


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--yaws', type=_floats, default=(0.0, 15.0, 30.0, 45.0), help='degrees, comma separated')
    parser.add_argument('--laterals', type=_floats, default=(0.0, 0.5, 1.0, 2.0, 3.5, 4.0), help='metres right')
    parser.add_argument('--forwards', type=_floats, default=(0.0, 2.0, 4.0, 6.0), help='metres ahead')
    parser.add_argument('--seeds', type=int, default=3, help='scenes per grid cell')
    parser.add_argument('--noise-px', type=float, default=0.5, help='pixel noise (standard deviation)')
    parser.add_argument('--repeats', type=int, default=10, help='scenes of each outlier case')
    parser.add_argument('--output', type=Path, default=RESULTS, help='results file (Markdown)')
    args = parser.parse_args(argv)

    errors: dict[str, tuple[list[float], list[float]]] = {}
    old_fired, old_errors, cells, unverified = 0, [], 0, 0
    grid_scenes = []
    for index, (yaw, lateral, forward, _) in enumerate(
            itertools.product(args.yaws, args.laterals, args.forwards, range(args.seeds))):
        scene = scenes.two_view_scene(yaw, lateral, forward, noise_px=args.noise_px, seed=index)
        grid_scenes.append(scene)
        result = _verify(scene)
        cells += 1
        if not result.verified:
            unverified += 1
            continue
        rotation, direction = errors.setdefault(result.method, ([], []))
        rotation.append(scenes.rotation_error_deg(quaternion_to_rotation(result.rotation), scene.r_qp))
        direction.append(scenes.direction_error_deg(result.translation, scene))
        if result.method == 'essential':
            old = _old_rule(scene, result)
            if old is not None:
                old_fired += 1
                old_errors.append(old)

    seeds = range(args.repeats)
    cases = {'grid (400 true matches)': grid_scenes,
             '60 true among 460': [scenes.add_outliers(scenes.two_view_scene(
                 20.0, 1.0, 2.0, points=60, noise_px=args.noise_px, seed=s), 400, seed=100 + s) for s in seeds]}
    for count in (150, 460):  # a wrong place: one point of a scene, the rest uniform
        cases[f'wrong place, {count} uniform matches'] = [scenes.add_outliers(scenes.two_view_scene(
            0.0, 0.0, 2.0, points=1, seed=s), count - 1, seed=100 + s) for s in seeds]
    timings = {name: _timed(pairs) for name, pairs in cases.items()}

    grid = (f'yaw {", ".join(f"{v:g}" for v in args.yaws)} deg x lateral {", ".join(f"{v:g}" for v in args.laterals)}'
            f' m x forward {", ".join(f"{v:g}" for v in args.forwards)} m, {args.seeds} seeds per cell, '
            f'{args.noise_px:g} px noise, 400 points at 5-40 m, 346x260 px, f = 243 px')
    lines = ['# Relative pose on synthetic two-camera scenes', '',
             machine_header(cpu_model(), f'{os.cpu_count()} vCPUs'), '',
             f'Command: `{command_line(__file__, argv)}`', '', f'Grid: {grid}; `verify_matches` with '
             f'min_inliers={MIN_INLIERS}, ransac_threshold_px=1, confidence=0.999.', '',
             '| method | scenes | rotation error median / p90 / max (deg) | | | '
             'translation direction error median / p90 / max (deg) | | |',
             '| --- | --- | --- | --- | --- | --- | --- | --- |']
    for method, (rotation, direction) in sorted(errors.items()):
        lines.append(f'| {method} | {len(rotation)} | {_stats(rotation)} | {_stats(direction)} |')
    essential_count = len(errors.get('essential', ([],))[0])
    old_summary = _stats(old_errors, ' / ')
    lines += ['', f'Not verified: {unverified} of {cells} scenes. Rotation-only scenes carry no translation.', '',
              f'Baseline (same run): the old rule (pure rotation when it differs from the essential one by more '
              f'than {OLD_AGREEMENT_DEG:g} deg plus the median parallax angle, or parallax below '
              f'{OLD_NO_PARALLAX:g} px) would have fired in {old_fired} of {essential_count} '
              f'essential scenes, returning a rotation with error median / p90 / max {old_summary} deg '
              f'and no translation.', '',
              '| case | pairs | verified | inliers min-max | ms per pair p50 / p95 |',
              '| --- | --- | --- | --- | --- |']
    for name, (seconds, results) in timings.items():
        verified = f'{sum(r.verified for r in results)}'
        inliers = f'{min(r.inliers for r in results)}-{max(r.inliers for r in results)}'
        lines.append(f'| {name} | {len(seconds)} | {verified} | {inliers} | '
                     f'{np.percentile(seconds, 50) * 1e3:.1f} / {np.percentile(seconds, 95) * 1e3:.1f} |')
    write_results(args.output, '\n'.join(lines) + '\n', keep_notes=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
