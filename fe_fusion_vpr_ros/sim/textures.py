"""Procedural albedo and emission textures of a world, generated once per world seed.

Appearance is stored, not recomputed per pixel: each facade side, the ground and every
prop get texel arrays (5 cm texels) generated from seeds of the world and the block or
prop index, so that a revisit samples the same values and rendering is a gather. Night
light sources (lit windows, shop signs, lamp heads) are a separate emission texture so
one world serves every condition: :mod:`fe_fusion_vpr_ros.sim.render` bakes albedo x
illumination + emission into radiance for the condition at hand.

Facade atlases are indexed [side, row (height), column (arc length)], the ground atlas
[row (lateral, from ``-GROUND_HALF_WIDTH_M``), column (arc length)].
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fe_fusion_vpr_ros.sim.world import BLOCK_KINDS, PROP_KINDS, ROAD_HALF_WIDTH_M, World, seed_sequence

__all__ = ['FACADE_MAX_HEIGHT_M', 'GROUND_HALF_WIDTH_M', 'TEXEL_M', 'PropTexture', 'WorldTextures',
           'make_textures']

TEXEL_M = 0.05
FACADE_MAX_HEIGHT_M = 24.0
GROUND_HALF_WIDTH_M = 16.0


@dataclass(frozen=True, eq=False)
class PropTexture:
    """Albedo, coverage (alpha) and emission of one billboard, rows from the ground up."""

    albedo: np.ndarray
    alpha: np.ndarray
    emission: np.ndarray


@dataclass(frozen=True, eq=False)
class WorldTextures:
    """Every texel of a world; see the module docstring for the layouts."""

    facade_albedo: np.ndarray
    facade_emission: np.ndarray
    ground_albedo: np.ndarray
    props: tuple[PropTexture, ...]


def _rng(*key: int) -> np.random.Generator:
    return np.random.default_rng(seed_sequence(*key))


def _value_noise(rng: np.random.Generator, shape: tuple[int, int], cell_m: float) -> np.ndarray:
    """Smooth zero-mean noise (about unit std) with features of ``cell_m`` metres."""
    cell = max(cell_m / TEXEL_M, 1.0)
    grid = rng.standard_normal((int(shape[0] / cell) + 3, int(shape[1] / cell) + 3)).astype(np.float32)
    big = cv2.resize(grid, (int(grid.shape[1] * cell), int(grid.shape[0] * cell)), interpolation=cv2.INTER_CUBIC)
    return big[:shape[0], :shape[1]]


def _window_grid(u_m: np.ndarray, z_m: np.ndarray, rng: np.random.Generator, *, first_floor: float,
                 top: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Window mask, frame mask and per-window ids over a block's (z, u) texel grid."""
    floor_height = rng.uniform(3.0, 3.6)
    width = rng.uniform(0.9, 1.6)
    spacing = width + rng.uniform(0.7, 2.0)
    glass_height = rng.uniform(1.2, 1.8)
    sill = rng.uniform(0.8, 1.0)
    phase = rng.uniform(0, spacing)
    column = np.floor((u_m + phase) / spacing)
    in_column = (u_m + phase) - column * spacing
    floor = np.floor(z_m / floor_height)
    in_floor = z_m - floor * floor_height - sill
    rows_ok = (z_m >= first_floor) & (z_m < top - 0.6)
    frame = 0.08
    window = (in_column[None, :] < width) & (in_floor[:, None] >= 0) & (in_floor[:, None] < glass_height)
    framed = ((in_column[None, :] < width + frame) & (in_floor[:, None] >= -frame)
              & (in_floor[:, None] < glass_height + frame))
    ids = floor[:, None] * 997 + column[None, :]
    return window & rows_ok[:, None], framed & rows_ok[:, None] & ~window, ids


def _facade_block(rng: np.random.Generator, kind: str, length_m: float, height_m: float, rows: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(albedo, emission) of one block, shape (rows, columns)."""
    cols = max(round(length_m / TEXEL_M), 1)
    u_m = np.arange(cols, dtype=np.float32) * TEXEL_M
    z_m = np.arange(rows, dtype=np.float32) * TEXEL_M
    base = float(rng.uniform(0.25, 0.65))
    emission = np.zeros((rows, cols), dtype=np.float32)
    if kind == 'gap':
        return np.zeros((rows, cols), dtype=np.float32), emission
    if kind == 'blank':
        albedo = base * (1 + 0.03 * _value_noise(rng, (rows, cols), 3.0) + 0.01 * _value_noise(rng, (rows, cols), 0.3))
        return np.where(z_m[:, None] < height_m, albedo, 0.0).astype(np.float32), emission
    if kind == 'park':
        hedge = 0.09 * (1 + 0.06 * _value_noise(rng, (rows, cols), 0.6))
        return np.where(z_m[:, None] < height_m, hedge, 0.0).astype(np.float32), emission
    grain = 0.03 * _value_noise(rng, (rows, cols), 0.15) + 0.08 * _value_noise(rng, (rows, cols), 2.5)
    albedo = base * (1 + grain)
    window, framed, ids = _window_grid(u_m, z_m, rng, first_floor=3.0, top=height_m)
    glass_table = base * rng.uniform(0.25, 0.6, size=4096).astype(np.float32)
    lit_table = rng.random(4096) < 0.3
    window_index = (ids.astype(np.int64) % 4096)[window]
    albedo[window] = glass_table[window_index]
    albedo[framed] = min(base * 1.2, 0.9)
    emission[window] = np.where(lit_table[window_index], 0.03, 0.0)
    cornice = (z_m > height_m - 0.4) & (z_m < height_m)
    albedo[cornice] = base * 1.25
    albedo[z_m < 0.4] *= 0.7
    if kind == 'shops':
        shop_width = rng.uniform(3.0, 6.0)
        in_shop = np.mod(u_m, shop_width)
        pane = ((z_m[:, None] > 0.4) & (z_m[:, None] < 2.6)
                & (in_shop[None, :] > 0.3) & (in_shop[None, :] < shop_width - 0.3))
        albedo[pane] = 0.08 + 0.04 * np.sin(u_m * 3.1)[None, :].repeat(rows, 0)[pane]
        emission[pane] = 0.05
        sign_band = (z_m > 2.8) & (z_m < 3.6)
        letters = (rng.random((1, cols)) < 0.5).astype(np.float32)
        letters = cv2.resize(letters[:, ::6], (cols, 1), interpolation=cv2.INTER_NEAREST)
        sign = 0.85 - 0.6 * letters * ((z_m[sign_band] > 2.95) & (z_m[sign_band] < 3.45))[:, None]
        albedo[sign_band] = sign
        emission[sign_band] = 0.04 * sign
    else:
        door = rng.uniform(1.0, max(length_m - 2.0, 1.1))
        door_mask = (z_m[:, None] < 2.2) & (np.abs(u_m - door)[None, :] < 0.6)
        albedo[door_mask] = 0.1
    above = z_m >= height_m
    albedo[above] = 0.0
    emission[above] = 0.0
    return np.clip(albedo, 0.02, 0.95).astype(np.float32), emission


def _ground(world: World, cols: int) -> np.ndarray:
    """Asphalt with lane markings, kerbs, paved sidewalks, crossings and patches."""
    rng = _rng(world.seed, 10)
    rows = round(2 * GROUND_HALF_WIDTH_M / TEXEL_M)
    y_m = (np.arange(rows, dtype=np.float32) + 0.5) * TEXEL_M - GROUND_HALF_WIDTH_M
    s_m = (np.arange(cols, dtype=np.float32) + 0.5) * TEXEL_M
    abs_y = np.abs(y_m)[:, None]
    road = abs_y < ROAD_HALF_WIDTH_M
    near_crossing = np.zeros(cols, dtype=bool)
    for crossing in world.intersections:
        near_crossing |= np.abs(s_m - crossing) < 6.0
    road = road | near_crossing[None, :]
    asphalt = 0.11 * (1 + 0.03 * _value_noise(rng, (rows, cols), 0.15) + 0.08 * _value_noise(rng, (rows, cols), 3.0))
    tiles = 0.3 * (1 + 0.05 * _value_noise(rng, (rows, cols), 0.2))
    joints = (np.mod(y_m, 0.6) < 0.1)[:, None] | (np.mod(s_m, 0.6) < 0.1)[None, :]
    tiles = np.where(joints, 0.26, tiles)
    ground = np.where(road, asphalt, tiles)
    ground[(abs_y >= ROAD_HALF_WIDTH_M) & (abs_y < ROAD_HALF_WIDTH_M + 0.25) & ~near_crossing[None, :]] = 0.45
    dashes = np.mod(s_m, 9.0) < 3.0
    centre = (np.abs(y_m) < 0.075)[:, None] & (dashes & ~near_crossing)[None, :]
    edge = ((abs_y > ROAD_HALF_WIDTH_M - 0.35) & (abs_y < ROAD_HALF_WIDTH_M - 0.2)) & ~near_crossing[None, :]
    ground[centre | edge] = 0.6
    for crossing in world.intersections:
        for sign in (-1.0, 1.0):
            zebra = np.abs(s_m - (crossing + sign * 8.5)) < 1.5
            stripes = (np.mod(y_m, 1.0) < 0.5) & (np.abs(y_m) < ROAD_HALF_WIDTH_M)
            ground[np.ix_(stripes, zebra)] = 0.65
    for _ in range(int(world.route_length / 15)):
        s0, y0 = rng.uniform(0, world.route_length), rng.uniform(-ROAD_HALF_WIDTH_M, ROAD_HALF_WIDTH_M)
        half_s, half_y = rng.uniform(0.3, 2.0), rng.uniform(0.3, 1.2)
        cs = slice(max(int((s0 - half_s) / TEXEL_M), 0), min(int((s0 + half_s) / TEXEL_M), cols))
        lo, hi = y0 - half_y + GROUND_HALF_WIDTH_M, y0 + half_y + GROUND_HALF_WIDTH_M
        cy = slice(int(lo / TEXEL_M), int(hi / TEXEL_M))
        ground[cy, cs] *= rng.uniform(0.6, 1.5)
    return np.clip(ground, 0.02, 0.9).astype(np.float32)


def _prop(rng: np.random.Generator, kind: str, width: float, height: float) -> PropTexture:
    rows, cols = max(int(height / TEXEL_M), 2), max(int(width / TEXEL_M), 2)
    z_m = (np.arange(rows, dtype=np.float32) + 0.5) * TEXEL_M
    u = (np.arange(cols, dtype=np.float32) + 0.5) / cols - 0.5
    emission = np.zeros((rows, cols), dtype=np.float32)
    shade = (1 - 0.5 * np.abs(u) * 2)[None, :]
    if kind == 'lamp':
        albedo = np.broadcast_to(0.35 * shade, (rows, cols)).copy()
        alpha = np.ones((rows, cols), dtype=bool)
        head = z_m > height - 0.35
        albedo[head] = 0.8
        emission[head] = 3.0
    elif kind == 'tree':
        trunk_top = height * rng.uniform(0.3, 0.45)
        zz, uu = np.meshgrid(z_m, u, indexing='ij')
        crown = ((zz - (trunk_top + height) / 2) / ((height - trunk_top) / 2)) ** 2 + (2 * uu) ** 2 < 1
        leaves = _value_noise(rng, (rows, cols), 0.25) > -0.6
        alpha = (crown & leaves) | ((zz < trunk_top + 0.3) & (np.abs(uu) < 0.04 + 0.1 / width))
        albedo = np.where(crown, 0.1 * (1 + 0.12 * _value_noise(rng, (rows, cols), 0.15)), 0.2 * shade)
    else:
        zz, uu = np.meshgrid(z_m, u, indexing='ij')
        panel = zz > height - 0.8
        alpha = panel | (np.abs(uu) < 0.05 / width)
        bars = ((_value_noise(rng, (rows, cols), 0.12) > 0.3) & (zz > height - 0.7) & (zz < height - 0.1)
                & (np.abs(uu) < 0.42))
        albedo = np.where(panel, np.where(bars, 0.15, 0.8), 0.35)
    return PropTexture(albedo=np.clip(albedo, 0.02, 0.95).astype(np.float32), alpha=alpha, emission=emission)


def make_textures(world: World) -> WorldTextures:
    """Generate every texture of ``world``; deterministic in the world seed."""
    cols = round(world.route_length / TEXEL_M)
    rows = round(FACADE_MAX_HEIGHT_M / TEXEL_M)
    albedo = np.zeros((2, rows, cols), dtype=np.float32)
    emission = np.zeros((2, rows, cols), dtype=np.float32)
    for index in range(len(world.block_start)):
        side = 0 if world.block_side[index] > 0 else 1
        start = round(world.block_start[index] / TEXEL_M)
        end = min(round(world.block_end[index] / TEXEL_M), cols)
        block_albedo, block_emission = _facade_block(
            _rng(world.seed, 20, index), BLOCK_KINDS[world.block_kind[index]],
            (end - start) * TEXEL_M, float(world.block_height[index]), rows)
        albedo[side, :, start:end] = block_albedo[:, :end - start]
        emission[side, :, start:end] = block_emission[:, :end - start]
    props = tuple(
        _prop(_rng(world.seed, 30, index), PROP_KINDS[world.prop_kind[index]],
              float(world.prop_width[index]), float(world.prop_height[index]))
        for index in range(len(world.prop_s)))
    return WorldTextures(facade_albedo=albedo, facade_emission=emission, ground_albedo=_ground(world, cols),
                         props=props)
