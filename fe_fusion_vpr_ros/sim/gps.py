"""Simulated GNSS fixes (sensor_msgs/NavSatFix) around a fixed geodetic origin.

Ground truth lives in the metric ``map`` frame (east, north, up around ``origin``). A
fix is the true position plus a slowly wandering bias (first-order Gauss-Markov, as
multipath and atmosphere make consumer receivers drift by metres over tens of seconds)
and white noise, converted to latitude/longitude with a local tangent-plane model on the
WGS84 ellipsoid (meridian and prime-vertical radii at the origin; error well under a
centimetre over a few kilometres). :func:`geodetic_to_local` is the exact inverse, so
consumers (database build, evaluation) can bring fixes back to metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fe_fusion_vpr_ros.sim.world import seed_sequence

__all__ = ['BRISBANE_ORIGIN', 'GeodeticOrigin', 'GpsConfig', 'GpsFixes', 'geodetic_to_local',
           'local_to_geodetic', 'simulate_fixes']

_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3


@dataclass(frozen=True)
class GeodeticOrigin:
    """Latitude/longitude (degrees) and altitude (m) of the ``map`` frame's origin."""

    latitude_deg: float
    longitude_deg: float
    altitude_m: float

    def radii(self) -> tuple[float, float]:
        """(north, east) metres per radian at the origin."""
        lat = np.deg2rad(self.latitude_deg)
        w = 1 - _WGS84_E2 * np.sin(lat) ** 2
        meridian = _WGS84_A * (1 - _WGS84_E2) / w ** 1.5
        prime_vertical = _WGS84_A / np.sqrt(w)
        return float(meridian), float(prime_vertical * np.cos(lat))


#: The Brisbane-Event-VPR area (St Lucia, Brisbane): simulated bags geotag there.
BRISBANE_ORIGIN = GeodeticOrigin(latitude_deg=-27.4975, longitude_deg=153.0137, altitude_m=20.0)


def local_to_geodetic(east: np.ndarray, north: np.ndarray, up: np.ndarray, origin: GeodeticOrigin
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``map`` metres -> (latitude deg, longitude deg, altitude m)."""
    north_radius, east_radius = origin.radii()
    latitude = origin.latitude_deg + np.rad2deg(np.asarray(north) / north_radius)
    longitude = origin.longitude_deg + np.rad2deg(np.asarray(east) / east_radius)
    return latitude, longitude, origin.altitude_m + np.asarray(up)


def geodetic_to_local(latitude: np.ndarray, longitude: np.ndarray, altitude: np.ndarray,
                      origin: GeodeticOrigin) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(latitude deg, longitude deg, altitude m) -> ``map`` metres (east, north, up)."""
    north_radius, east_radius = origin.radii()
    east = np.deg2rad(np.asarray(longitude) - origin.longitude_deg) * east_radius
    north = np.deg2rad(np.asarray(latitude) - origin.latitude_deg) * north_radius
    return east, north, np.asarray(altitude) - origin.altitude_m


@dataclass(frozen=True)
class GpsConfig:
    """Receiver error model and rate."""

    rate_hz: float = 10.0
    white_std_m: float = 0.5
    bias_std_m: float = 1.5
    bias_time_constant_s: float = 30.0
    vertical_factor: float = 1.8     # vertical error relative to horizontal
    origin: GeodeticOrigin = BRISBANE_ORIGIN


@dataclass(frozen=True, eq=False)
class GpsFixes:
    """Fixes at times ``t`` (s): geodetic position and the reported 1-sigma (m)."""

    t: np.ndarray
    latitude: np.ndarray
    longitude: np.ndarray
    altitude: np.ndarray
    horizontal_std_m: float
    vertical_std_m: float


def simulate_fixes(t: np.ndarray, east: np.ndarray, north: np.ndarray, up: np.ndarray, *, seed: int,
                   config: GpsConfig | None = None) -> GpsFixes:
    """Noisy fixes of the true positions (east, north, up) at times ``t``."""
    config = config or GpsConfig()
    rng = np.random.default_rng(seed_sequence(seed, 11))
    count = len(t)
    step = np.diff(t, prepend=t[0] if count else 0.0)
    keep = np.exp(-step / config.bias_time_constant_s)
    drive = rng.standard_normal((count, 3)) * config.bias_std_m * np.sqrt(1 - keep ** 2)[:, None]
    bias = np.empty((count, 3))
    state = rng.standard_normal(3) * config.bias_std_m
    for index in range(count):  # one step per fix (10 Hz), not per pixel or event
        state = keep[index] * state + drive[index]
        bias[index] = state
    error = bias + rng.standard_normal((count, 3)) * config.white_std_m
    error[:, 2] *= config.vertical_factor
    latitude, longitude, altitude = local_to_geodetic(east + error[:, 0], north + error[:, 1], up + error[:, 2],
                                                      config.origin)
    horizontal = float(np.hypot(config.white_std_m, config.bias_std_m))
    return GpsFixes(t=np.asarray(t, dtype=np.float64), latitude=latitude, longitude=longitude, altitude=altitude,
                    horizontal_std_m=horizontal, vertical_std_m=horizontal * config.vertical_factor)
