"""Physical sanity of the simulated DAVIS346: what frames and events must and must not show."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from fe_fusion_vpr_ros.sim import SimulationConfig, SimulationError, Trajectory, TraverseSimulation, load_world
from fe_fusion_vpr_ros.sim.conditions import get_condition
from fe_fusion_vpr_ros.sim.dvs import DvsSimulator
from fe_fusion_vpr_ros.sim.lighting import bake, sun_direction
from fe_fusion_vpr_ros.sim.render import Renderer
from fe_fusion_vpr_ros.sim.world import BLOCK_KINDS
from msg_adapters import EVENT_DTYPE

PIXELS = 346 * 260


def _drive(world_seed: int, condition: str, s0: float, speed: float, *, duration: float = 0.4,
           route_length: float = 80.0, yaw: np.ndarray | float = 0.0) -> list:
    t = np.linspace(0.0, duration, 201)
    yaw_samples = yaw(t) if callable(yaw) else yaw
    trajectory = Trajectory.from_samples(t, s0 + speed * t, 1.75, yaw_samples)
    return list(TraverseSimulation(world_seed, condition, 1, route_length=route_length, trajectory=trajectory))


def _event_count(frames: list) -> int:
    return sum(len(frame.events) for frame in frames[1:])


def test_stationary_camera_gives_background_noise_rate_and_an_informative_frame() -> None:
    frames = _drive(3, 'daytime', 20.0, 0.0, duration=1.0)
    expected = get_condition('daytime').dvs_noise_rate_hz * PIXELS * 1.0
    count = _event_count(frames)
    assert abs(count - expected) < 5 * np.sqrt(expected), (count, expected)
    image = frames[-1].image
    assert image.std() > 20 and (image == 255).mean() < 0.5


def test_event_rate_rises_with_speed() -> None:
    counts = [_event_count(_drive(3, 'daytime', 20.0, speed)) for speed in (2.0, 5.0, 10.0)]
    assert counts[0] < counts[1] < counts[2], counts
    assert counts[0] > 20 * get_condition('daytime').dvs_noise_rate_hz * PIXELS * 0.4


def _kind_at(world, s: float, side: int) -> str:
    mine = world.block_side == side
    index = np.searchsorted(world.block_start[mine], s % world.route_length, side='right') - 1
    return BLOCK_KINDS[world.block_kind[mine][index]]


def test_event_rate_rises_with_texture() -> None:
    world, _ = load_world(5, 300.0)
    start, _ = world.low_texture_stretches[0]
    textured = next(s for s in np.arange(0.0, 300.0, 2.0) if all(
        _kind_at(world, s + ahead, side) in {'building', 'shops'} for ahead in range(0, 40, 5) for side in (1, -1)))
    low = _event_count(_drive(5, 'daytime', start + 2.0, 8.0, route_length=300.0))
    high = _event_count(_drive(5, 'daytime', float(textured), 8.0, route_length=300.0))
    assert high > 1.3 * low, (low, high)


def _sun_ahead(world_seed: int, route_length: float) -> float:
    condition = get_condition('sunset')
    world, textures = load_world(world_seed, route_length)
    renderer = Renderer(world, bake(world, textures, condition))
    sun = sun_direction(condition)
    for s in np.arange(0.0, route_length, 1.0):
        relative = float(np.angle(np.exp(1j * (np.arctan2(sun[1], sun[0]) - world.route_pose(s)[2]))))
        if abs(relative) < 0.15 and renderer.sun_visibility(s, 1.75, relative) > 0.99:
            return float(s)
    pytest.fail('no stretch of the route drives towards a visible sunset sun')


def test_glare_saturates_the_frame_and_still_fires_events_at_its_edges() -> None:
    s0 = _sun_ahead(3, 300.0)
    frames = _drive(3, 'sunset', s0, 8.0, route_length=300.0, yaw=lambda t: 0.02 * np.sin(2 * np.pi * 2 * t))
    image = frames[-1].image
    saturated = image >= 250
    saturated[:135] = False  # below the horizon only: the sky saturates at sunset too
    assert saturated.mean() > 0.02
    events = np.concatenate([frame.events for frame in frames[1:]])
    counts = np.bincount(events['y'].astype(np.int64) * 346 + events['x'], minlength=PIXELS).reshape(260, 346)
    kernel = np.ones((9, 9), np.uint8)
    edge = cv2.dilate(saturated.astype(np.uint8), kernel).astype(bool) & ~cv2.erode(
        saturated.astype(np.uint8), kernel).astype(bool)
    noise_per_pixel = get_condition('sunset').dvs_noise_rate_hz * 0.4
    assert counts[edge].mean() > 20 * noise_per_pixel


def test_night_frames_are_dim_and_noisy() -> None:
    day = _drive(3, 'daytime', 20.0, 0.0, duration=0.2)[-1]
    night = _drive(3, 'night', 20.0, 0.0, duration=0.2)[-1]
    assert night.gain > 4 * day.gain and night.exposure_s > 5 * day.exposure_s
    day_noise = np.abs(np.diff(day.image.astype(float), axis=1)).mean()
    night_noise = np.abs(np.diff(night.image.astype(float), axis=1)).mean()
    assert night_noise > day_noise


def test_dvs_crossings_thresholds_refractory_and_time_order() -> None:
    dvs = DvsSimulator(4, 1, noise_rate_hz=0.0, seed=1)
    thresholds = dvs.threshold_on.copy()
    assert np.all(np.abs(thresholds - 0.2) < 0.2)
    dvs.reset(np.full((1, 4), 1.0, np.float32), 0)
    # Pixel 0 rises by 1.0 in log units within 10 ms: about 1 / threshold ON events,
    # spread over the step, at least one refractory period (1 ms) apart.
    bright = np.array([[np.e, 1.0, 1.0, 1.0 / np.e]], dtype=np.float32)
    events = dvs.step(bright, 10_000_000)
    assert events.dtype == EVENT_DTYPE
    on = events[events['x'] == 0]
    assert len(on) == int(1.0 / thresholds[0] + 1e-4) and np.all(on['p'] == 1)
    assert np.all(np.diff(on['t']) >= 1_000_000) and np.all(np.diff(events['t']) >= 0)
    assert np.all(on['t'] % 1000 == 0) and on['t'][-1] <= 10_000_000
    off = events[events['x'] == 3]
    assert len(off) >= 3 and np.all(off['p'] == 0)
    assert not np.any(np.isin(events['x'], [1, 2]))
    with pytest.raises(SimulationError, match='must increase'):
        dvs.step(bright, 10_000_000)


def test_refractory_period_caps_events_per_pixel() -> None:
    dvs = DvsSimulator(1, 1, noise_rate_hz=0.0, seed=1)
    dvs.reset(np.ones((1, 1), np.float32), 0)
    events = dvs.step(np.full((1, 1), np.exp(5.0), np.float32), 2_000_000)  # 25 crossings in 2 ms
    assert 1 <= len(events) <= 3


def test_simulation_config_is_validated() -> None:
    with pytest.raises(SimulationError, match='max_substeps'):
        TraverseSimulation(3, 'daytime', 1, route_length=80.0, config=SimulationConfig(max_substeps=0))
