"""Per-edge uncertainty (verification/uncertainty.py): the measured model, its scaling and its edges without a pose."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from fe_fusion_vpr_ros.verification import (
    EDGE_SIGMAS_DEG,
    MAX_SHRINK,
    MIN_INLIERS,
    UNKNOWN_VARIANCE,
    VerificationError,
    edge_variances,
)

RESULTS = Path(__file__).resolve().parents[1] / 'bench' / 'results' / 'bench_edge_uncertainty.md'


def _variances(sigmas_deg: tuple[float, ...], shrink: float) -> list[float]:
    return [math.radians(s) ** 2 / shrink ** 2 for s in sigmas_deg]


def test_the_sigmas_are_the_measured_ones_at_min_inliers_and_shrink_as_one_over_root_inliers() -> None:
    roll, pitch, yaw, direction = EDGE_SIGMAS_DEG[('essential', 'intensity')]
    at_30 = edge_variances('essential', 'intensity', MIN_INLIERS)
    assert at_30 == pytest.approx(_variances((direction, direction, direction, roll, pitch, yaw), 1.0))
    # Four times the inliers: half the sigma, a quarter of the variance.
    assert edge_variances('essential', 'intensity', 4 * MIN_INLIERS) == pytest.approx([v / 4 for v in at_30])
    # Fewer than 30 (a lowered min_inliers): larger than at 30.
    assert all(a > b for a, b in zip(edge_variances('essential', 'intensity', 15), at_30, strict=True))
    # No more than MAX_SHRINK times smaller, however many inliers.
    capped = edge_variances('essential', 'intensity', 10**6)
    assert capped == pytest.approx([v / MAX_SHRINK ** 2 for v in at_30])


def test_a_rotation_only_edge_has_no_translation_information_and_no_pose_no_covariance() -> None:
    rotation = edge_variances('rotation', 'intensity', 60)
    assert rotation[:3] == (UNKNOWN_VARIANCE,) * 3
    assert all(0 < v < 1e-2 for v in rotation[3:])  # a few degrees at most
    for method in ('fundamental', 'homography', 'failed', 'not_run', 'none'):
        assert edge_variances(method, 'intensity', 80) is None
    with pytest.raises(VerificationError, match='inliers'):
        edge_variances('essential', 'intensity', 0)


def test_an_unmeasured_modality_is_trusted_no_more_than_the_worst_measured_one() -> None:
    for method in ('essential', 'rotation'):
        measured = [edge_variances(method, modality, 50) for (m, modality) in EDGE_SIGMAS_DEG if m == method]
        unmeasured = edge_variances(method, 'a modality never measured', 50)
        for axis in range(6):
            assert unmeasured[axis] == pytest.approx(max(row[axis] for row in measured))


def test_the_model_is_the_benchmark_table() -> None:
    """The code's sigmas are the ones bench/results/bench_edge_uncertainty.md records (rounded there)."""
    rows = {}
    for line in RESULTS.read_text().splitlines():
        cells = [c.strip() for c in line.strip('|').split('|')]
        if len(cells) == 10 and cells[0] in ('essential', 'rotation') and re.fullmatch(r'[\d.]+', cells[4]):
            rows[(cells[0], cells[1])] = tuple(float(c) if c != 'n/a' else math.nan
                                               for c in (cells[4], cells[5], cells[6], cells[8]))
    assert set(EDGE_SIGMAS_DEG) <= set(rows)
    for key, sigmas in EDGE_SIGMAS_DEG.items():
        assert sigmas == pytest.approx(rows[key], nan_ok=True), key
