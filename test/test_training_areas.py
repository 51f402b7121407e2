"""Areas joined into one training set: one database, each area's places far from every other's."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from fe_fusion_vpr_ros.training import Samples
from fe_fusion_vpr_ros.training.areas import AREA_GAP_M, DATABASE_TRAVERSE, AreasOverlapWarning, join_areas
from fe_fusion_vpr_ros.training.errors import TrainingError


def _area(xs: list[float], traverses: list[str], value: float) -> Samples:
    count = len(xs)
    positions = np.column_stack([xs, np.arange(count, dtype=float), np.zeros(count)])
    return Samples.from_arrays(np.full((count, 1, 4, 4), value), np.zeros((count, 2, 4, 4)),
                               np.arange(count), positions, traverses)


def test_two_areas_in_frames_of_their_own_become_one_database_far_apart() -> None:
    # Both areas start at the origin of their own frame, as two simulated worlds do.
    first = _area([0.0, 10.0, 0.0, 10.0], ['00-a', '00-a', '01-q', '01-q'], 1.0)
    second = _area([-5.0, 40.0, 0.0, 38.0], ['00-b', '00-b', '01-q', '01-r'], 2.0)
    joined = join_areas([first, second])
    assert joined.traverse_names() == (DATABASE_TRAVERSE, 'area1:01-q', 'area2:01-q', 'area2:01-r')
    assert joined.indices_of(DATABASE_TRAVERSE).tolist() == [0, 1, 4, 5]
    # Each area keeps its own geometry; the second begins AREA_GAP_M past the first's farthest place.
    np.testing.assert_array_equal(joined.positions[:4], first.positions)
    np.testing.assert_array_equal(joined.positions[4:] - joined.positions[4], second.positions - second.positions[0])
    assert joined.positions[4:, 0].min() == pytest.approx(10.0 + AREA_GAP_M)
    gaps = np.linalg.norm(joined.positions[:4, None, :] - joined.positions[None, 4:, :], axis=2)
    assert gaps.min() >= AREA_GAP_M
    np.testing.assert_array_equal(joined.frames[:, 0, 0, 0], [1, 1, 1, 1, 2, 2, 2, 2])
    assert join_areas([first]) is first


def test_areas_that_share_a_frame_and_meet_are_warned_about() -> None:
    first = _area([0.0, 10.0, 0.0], ['00-a', '00-a', '01-q'], 1.0)
    near = _area([30.0, 45.0, 31.0], ['00-b', '00-b', '01-q'], 2.0)
    with pytest.warns(AreasOverlapWarning, match='training areas 1 and 2 come within 25 m'):
        join_areas([first, near], shared_frame=True)
    far = _area([500.0, 510.0, 501.0], ['00-b', '00-b', '01-q'], 2.0)
    with warnings.catch_warnings():
        warnings.simplefilter('error', AreasOverlapWarning)
        join_areas([first, far], shared_frame=True)
        join_areas([first, near])  # frames of their own: coordinates say nothing about each other


def test_an_area_without_positions_is_refused() -> None:
    blind = _area([0.0, 1.0], ['00-b', '01-q'], 2.0)
    blind = Samples.from_arrays(blind.frames, blind.events, blind.stamps_ns, np.full((2, 3), np.nan), blind.traverses)
    with pytest.raises(TrainingError, match='training area 2: no sample has a position'):
        join_areas([_area([0.0, 1.0], ['00-a', '01-q'], 1.0), blind])
