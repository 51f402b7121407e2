"""Bake a world's textures into linear radiance for one condition.

Lighting in this world is static per place except for the car's own headlights: sky
light, direct sun (Lambertian, with each facade's real orientation taken from the route
heading at its arc length, so the same street is sunlit on one side at sunset and on the
other at sunrise), street-lamp pools and lit windows. Baking it into the textures once
per condition leaves a single gather per pixel for the renderer. Each baked atlas comes
in three levels of detail (5, 20 and 80 cm texels, area-averaged) so that far surfaces
are sampled without aliasing, which would otherwise fire spurious events.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fe_fusion_vpr_ros.sim.conditions import Condition
from fe_fusion_vpr_ros.sim.textures import GROUND_HALF_WIDTH_M, TEXEL_M, WorldTextures
from fe_fusion_vpr_ros.sim.world import PROP_KINDS, World

__all__ = ['LAMP_INTENSITY', 'LOD_FACTORS', 'BakedWorld', 'bake', 'sun_direction']

#: Downsampling factor of each level of detail relative to the 5 cm texels.
LOD_FACTORS: tuple[int, ...] = (1, 4, 16)
#: Street lamp intensity in the relative radiance units (about 0.005 under a 7 m lamp).
LAMP_INTENSITY = 0.25
_LAMP_HEIGHT_M = 7.0
_COARSE_M = 0.5


@dataclass(frozen=True, eq=False)
class BakedWorld:
    """Radiance atlases per level of detail plus baked billboards for one condition.

    ``facade[level]`` has shape (2 sides, rows, columns), ``ground[level]`` (rows,
    columns); ``ground_albedo`` mirrors ``ground`` for the headlight term at night.
    """

    condition: Condition
    facade: tuple[np.ndarray, ...]
    ground: tuple[np.ndarray, ...]
    ground_albedo: tuple[np.ndarray, ...]
    props: tuple[tuple[np.ndarray, np.ndarray], ...]


def sun_direction(condition: Condition) -> np.ndarray:
    """Unit vector towards the sun in the ENU ``map`` frame."""
    elevation, azimuth = np.deg2rad(condition.sun_elevation_deg), np.deg2rad(condition.sun_azimuth_deg)
    return np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])


def _levels(atlas: np.ndarray) -> tuple[np.ndarray, ...]:
    """Area-averaged pyramid of a 2-D atlas (or a stack of them on axis 0)."""
    levels = []
    for factor in LOD_FACTORS:
        if factor == 1:
            levels.append(np.ascontiguousarray(atlas, dtype=np.float32))
            continue
        def shrink(plane: np.ndarray, factor: int = factor) -> np.ndarray:
            size = (max(plane.shape[1] // factor, 1), max(plane.shape[0] // factor, 1))
            return cv2.resize(plane, size, interpolation=cv2.INTER_AREA)
        levels.append(np.stack([shrink(p) for p in atlas]) if atlas.ndim == 3 else shrink(atlas))
    return tuple(levels)


def _lamp_light(world: World, shape: tuple[int, int], *, surface: str, side: int = 0) -> np.ndarray:
    """Irradiance from every street lamp on the ground or one facade side, at texel resolution."""
    lamps = world.prop_kind == PROP_KINDS.index('lamp')
    cols = round(world.route_length / _COARSE_M)
    s = (np.arange(cols) + 0.5) * _COARSE_M
    if surface == 'ground':
        lateral = (np.arange(int(2 * GROUND_HALF_WIDTH_M / _COARSE_M)) + 0.5) * _COARSE_M - GROUND_HALF_WIDTH_M
        height = np.zeros(1)
    else:
        height = (np.arange(int(shape[0] * TEXEL_M / _COARSE_M)) + 0.5) * _COARSE_M
        lateral = np.zeros(1)
    light = np.zeros((max(len(lateral), len(height)), cols))
    setback = _setback_per_column(world, s, side) if surface == 'facade' else None
    for lamp_s, lamp_y in zip(world.prop_s[lamps], world.prop_y[lamps], strict=True):
        ds = np.mod(s - lamp_s + world.route_length / 2, world.route_length) - world.route_length / 2
        if surface == 'ground':
            dy = lateral[:, None] - lamp_y
            dz = _LAMP_HEIGHT_M
            cosine = dz
        else:
            facade_y = (1 if side == 0 else -1) * setback
            dy = (facade_y - lamp_y)[None, :]
            dz = _LAMP_HEIGHT_M - height[:, None]
            cosine = np.abs(dy)
        light += LAMP_INTENSITY * cosine / np.maximum(ds[None, :] ** 2 + dy ** 2 + dz ** 2, 1.0) ** 1.5
    return cv2.resize(light.astype(np.float32), (shape[1], shape[0]), interpolation=cv2.INTER_LINEAR)


def _setback_per_column(world: World, s: np.ndarray, side: int) -> np.ndarray:
    mine = world.block_side == (1 if side == 0 else -1)
    starts, setbacks = world.block_start[mine], world.block_setback[mine]
    index = np.clip(np.searchsorted(starts, s, side='right') - 1, 0, len(starts) - 1)
    return setbacks[index]


def bake(world: World, textures: WorldTextures, condition: Condition) -> BakedWorld:
    """Radiance of every texel of ``world`` under ``condition``."""
    sun = sun_direction(condition)
    sun_on = condition.sun_irradiance if condition.sun_up else 0.0
    cols = textures.facade_albedo.shape[2]
    _, _, heading = world.route_pose((np.arange(cols) + 0.5) * TEXEL_M)
    facade = np.empty_like(textures.facade_albedo)
    for side, sign in ((0, 1.0), (1, -1.0)):
        # The facade faces the road: its normal is the route's right (left side) or left (right side).
        normal_x, normal_y = sign * np.sin(heading), -sign * np.cos(heading)
        lambert = np.maximum(normal_x * sun[0] + normal_y * sun[1], 0.0).astype(np.float32)
        illumination = 0.5 * condition.sky_irradiance + sun_on * lambert[None, :]
        if condition.artificial_light > 0:
            illumination = illumination + condition.artificial_light * _lamp_light(
                world, facade.shape[1:], surface='facade', side=side)
        facade[side] = textures.facade_albedo[side] * illumination
        facade[side] += condition.artificial_light * textures.facade_emission[side]
    ground_illumination = condition.sky_irradiance + sun_on * max(sun[2], 0.0)
    ground = textures.ground_albedo * np.float32(ground_illumination)
    if condition.artificial_light > 0:
        ground += textures.ground_albedo * condition.artificial_light * _lamp_light(
            world, ground.shape, surface='ground')
    prop_illumination = 0.5 * condition.sky_irradiance + 0.4 * sun_on * np.hypot(sun[0], sun[1])
    props = tuple(
        ((texture.albedo * np.float32(prop_illumination) + condition.artificial_light * texture.emission
          ).astype(np.float32), texture.alpha)
        for texture in textures.props)
    return BakedWorld(condition=condition, facade=_levels(facade), ground=_levels(ground),
                      ground_albedo=_levels(textures.ground_albedo), props=props)
