"""World, route, trajectory and condition registry of the simulator: determinism and bad input."""

from __future__ import annotations

import numpy as np
import pytest

from fe_fusion_vpr_ros.errors import FeFusionVprError
from fe_fusion_vpr_ros.sim import CONDITIONS, SimulationError, Trajectory, get_condition, make_trajectory, make_world
from fe_fusion_vpr_ros.sim.conditions import parse_conditions
from fe_fusion_vpr_ros.sim.textures import make_textures


def test_world_is_a_pure_function_of_its_seed() -> None:
    first, again, other = make_world(11, 300.0), make_world(11, 300.0), make_world(12, 300.0)
    np.testing.assert_array_equal(first.block_start, again.block_start)
    np.testing.assert_array_equal(first.prop_s, again.prop_s)
    assert not np.array_equal(first.block_setback[:5], other.block_setback[:5])
    tex_a, tex_b = make_textures(first), make_textures(again)
    np.testing.assert_array_equal(tex_a.facade_albedo, tex_b.facade_albedo)
    np.testing.assert_array_equal(tex_a.ground_albedo, tex_b.ground_albedo)


def test_route_is_closed_and_has_the_requested_length() -> None:
    world = make_world(3, 500.0)
    s = np.linspace(0, 500.0, 5001)
    x, y, heading = world.route_pose(s)
    assert np.hypot(x[-1] - x[0], y[-1] - y[0]) < 1e-6
    assert np.sum(np.hypot(np.diff(x), np.diff(y))) == pytest.approx(500.0, rel=2e-3)
    assert np.unwrap(heading)[-1] - heading[0] == pytest.approx(2 * np.pi, abs=1e-6)


def test_blocks_partition_each_side_and_low_texture_stretches_exist() -> None:
    world = make_world(5, 600.0)
    for side in (1, -1):
        mine = world.block_side == side
        starts, ends = world.block_start[mine], world.block_end[mine]
        assert starts[0] == 0.0 and ends[-1] == pytest.approx(600.0)
        np.testing.assert_allclose(starts[1:], ends[:-1])
    assert len(world.low_texture_stretches) >= 1
    assert world.is_low_texture(world.low_texture_stretches[0].mean())


def test_trajectory_drives_one_loop_with_a_full_stop() -> None:
    world = make_world(5, 300.0)
    trajectory = make_trajectory(world, 1)
    assert trajectory.s[-1] >= 300.0 and np.all(np.diff(trajectory.s) >= 0)
    assert trajectory.stops, 'every traverse stops at least once'
    start, end = trajectory.stops[0]
    s_stop = trajectory.at(np.linspace(start + 0.01, end - 0.01, 20))[0]
    assert np.ptp(s_stop) == 0.0
    other = make_trajectory(world, 2)
    assert not np.allclose(trajectory.lateral[:100], other.lateral[:100])


def test_unknown_condition_lists_the_valid_ones() -> None:
    with pytest.raises(SimulationError, match='dusk') as info:
        get_condition('dusk')
    for name in ('daytime', 'morning', 'sunrise', 'sunset', 'night'):
        assert name in str(info.value)
        assert name in CONDITIONS
    assert isinstance(info.value, FeFusionVprError)
    with pytest.raises(SimulationError, match='names no condition'):
        parse_conditions(' , ')
    assert [c.name for c in parse_conditions('night, sunset')] == ['night', 'sunset']


@pytest.mark.parametrize('length', [0.0, 10.0, -5.0, float('nan'), float('inf')])
def test_bad_route_length_is_refused(length: float) -> None:
    with pytest.raises(SimulationError, match='route length'):
        make_world(1, length)


def test_bad_trajectory_samples_are_refused() -> None:
    with pytest.raises(SimulationError, match='increasing times'):
        Trajectory.from_samples(np.array([0.0, 0.0, 1.0]), np.zeros(3))
