"""The scenario's ``[checks]`` table and the cross-checks that need the whole scenario (scenarios/README.md).

::

    [checks]
    area_margin_m = 50.0        # how far outside the mission's search area a UE may stand (m)
    ue_outside_area = "error"   # "warn": fly anyway, printing a warning (a UE the mission is not meant to find)

A UE (any waypoint of its path) farther than ``area_margin_m`` outside ``[mission] area`` is an error naming the UE's
key: the UAV flies the area only (§IV-E), so such a UE would be flown past without a word, most often a typo of a
coordinate or of the area. Kept apart from ``tools.scenario`` (which calls it) to keep that module small; it
imports nothing of it (errors are raised through the table's own ``error``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import pymap3d

OUTSIDE_AREA_MODES = ("error", "warn")


@dataclass(frozen=True)
class Checks:
    """``[checks]``: ``area_margin_m`` (m, ≥ 0) and ``ue_outside_area`` ("error" or "warn")."""

    area_margin_m: float = 50.0
    ue_outside_area: str = "error"


def parse_checks(t) -> Checks:
    """``[checks]`` from a ``tools.scenario._Table`` (errors name ``checks.KEY``)."""
    c = Checks(area_margin_m=t.number("area_margin_m", 50.0, lo=0.0, hi=100e3),
               ue_outside_area=t.string("ue_outside_area", "error", choices=OUTSIDE_AREA_MODES))
    t.finish()
    return c


def distance_outside(point: tuple[float, float], polygon: Sequence[tuple[float, float]]) -> float:
    """Distance (m) from ``point`` to the polygon's boundary when it lies outside, 0 inside (even-odd rule)."""
    x, y = point
    inside = False
    best = math.inf
    n = len(polygon)
    for i in range(n):
        (x0, y0), (x1, y1) = polygon[i], polygon[(i + 1) % n]
        if (y0 > y) != (y1 > y) and x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
            inside = not inside
        dx, dy = x1 - x0, y1 - y0
        L2 = dx * dx + dy * dy  # noqa: N806
        s = 0.0 if L2 == 0 else min(1.0, max(0.0, ((x - x0) * dx + (y - y0) * dy) / L2))
        best = min(best, math.hypot(x - (x0 + s * dx), y - (y0 + s * dy)))
    return 0.0 if inside else best


def check_ues_in_area(scenario, area, error: Callable[[str, str], Exception]) -> tuple[str, ...]:
    """Warnings for UEs beyond ``checks.area_margin_m`` outside ``area`` (``onboard.mission_config.AreaConfig``)
    when ``checks.ue_outside_area = "warn"``; raises ``error(key, reason)`` for the first such UE otherwise."""
    checks: Checks = scenario.checks
    o = scenario.origin
    warnings = []
    for i, ue in enumerate(scenario.ues):
        worst = 0.0
        for _, e, n, u in ue.path:
            lat, lon, _ = pymap3d.enu2geodetic(e, n, u, o.lat_deg, o.lon_deg, o.alt_m)
            worst = max(worst, distance_outside(area.to_enu(lat, lon), area.polygon_enu))
        if worst <= checks.area_margin_m:
            continue
        what = (f"UE {ue.id!r} is {worst:.0f} m outside the mission's search area (mission.area, "
                f"{area.width_m:.0f} m x {area.height_m:.0f} m), beyond checks.area_margin_m = "
                f"{checks.area_margin_m:g} m: the UAV searches the area only")
        if checks.ue_outside_area == "warn":
            warnings.append(what)
            continue
        key = f"ue[{i}].{'path' if len(ue.path) > 1 else 'position'}"
        raise error(key, what + '; move it, widen the area, or set checks.ue_outside_area = "warn"')
    return tuple(warnings)
