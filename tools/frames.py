"""The scenario's frames: its local ENU about ``[origin]`` and WGS-84 (pymap3d), home, and the steady wind as the
velocity it blows toward (NED)."""

from __future__ import annotations

import math

import pymap3d

from tools.scenario import Scenario

#: Child generators of the scenario seed, in spawn order. Append only.

# ------------------------------------------------------------------------------------------------------------
# geodesy


def enu_to_geodetic(scenario: Scenario, east: float, north: float, up: float) -> tuple[float, float, float]:
    """Scenario ENU (m) → (lat °, lon °, alt m)."""
    o = scenario.origin
    lat, lon, alt = pymap3d.enu2geodetic(east, north, up, o.lat_deg, o.lon_deg, o.alt_m)
    return float(lat), float(lon), float(alt)


def geodetic_to_enu(scenario: Scenario, lat: float, lon: float, alt: float) -> tuple[float, float, float]:
    """(lat °, lon °, alt m) → scenario ENU (m)."""
    o = scenario.origin
    e, n, u = pymap3d.geodetic2enu(lat, lon, alt, o.lat_deg, o.lon_deg, o.alt_m)
    return float(e), float(n), float(u)


def home_geodetic(scenario: Scenario) -> tuple[float, float, float]:
    """The UAV's home (lat °, lon °, alt m) from ``[uav].home``."""
    return enu_to_geodetic(scenario, *scenario.uav.home)


def wind_ned(scenario: Scenario) -> tuple[float, float]:
    """Steady wind as the velocity it blows toward, (north, east) m/s, from the scenario's meteorological
    convention (speed, direction it blows FROM, clockwise from north)."""
    w = scenario.wind
    d = math.radians(w.direction_deg)
    return -w.speed_ms * math.cos(d), -w.speed_ms * math.sin(d)
