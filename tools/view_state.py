"""What the operator's page shows, as JSON: the static scene of a scenario and the live state of a run.

Everything is in the scenario's local ENU frame (m about its origin, x east, y north), the frame of ``world.mcap``
(docs/view.md). :func:`scene` is the map (search area, obstacles, home, keep-in fence, gNB, the UEs' true positions
for the truth layer, the planned path); :class:`ViewState` holds the newest UAV state, the flown track, each UE's
estimate with its 95 % ellipse, the status bar and the timeline, fed from other threads (``tools.view_live``) and
read by the server (``tools.view_server``) — one lock, held only to copy.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

#: χ²(2 dof) quantile of 95 %: the 95 % ellipse's semi-axes are √(CHI2_95 · λ) of the covariance's eigenvalues.
CHI2_95 = 5.991464547107979
TRACK_MAX = 20_000  # track points kept (oldest dropped)
EVENTS_MAX = 5_000  # timeline entries kept
TRACK_MIN_STEP_M = 0.5  # a new track point once the UAV moved this far, or TRACK_MIN_DT_S passed
TRACK_MIN_DT_S = 1.0


def ellipse95(cov: Any) -> dict | None:
    """The 95 % error ellipse of a 2×2 covariance (m²): semi-axes ``a`` ≥ ``b`` (m) and the major axis's angle
    ``angle_deg`` counter-clockwise from east; None when ``cov`` is missing or not a finite positive 2×2."""
    if cov is None:
        return None
    try:
        c = np.asarray(cov, dtype=float)
    except (TypeError, ValueError):
        return None
    if c.shape[0] >= 2 and c.shape[1:] and c.shape[1] >= 2:
        c = c[:2, :2]
    if c.shape != (2, 2) or not np.all(np.isfinite(c)):
        return None
    w, v = np.linalg.eigh((c + c.T) / 2)
    if w[1] <= 0:
        return None
    a, b = math.sqrt(CHI2_95 * w[1]), math.sqrt(CHI2_95 * max(w[0], 0.0))
    return {"a": a, "b": b, "angle_deg": math.degrees(math.atan2(v[1, 1], v[0, 1]))}


def area_polygon(scenario) -> list[list[float]]:
    """The mission's search area in the scenario's ENU frame (as ``tools.world.World.area_polygon``)."""
    from onboard.mission_config import MissionConfig
    from tools.world import geodetic_to_enu

    try:
        cfg = MissionConfig.from_dict(scenario.mission_dict(), source=scenario.source)
    except ValueError:
        return []
    out = []
    for e, n in cfg.area.polygon_enu:
        lat, lon = cfg.area.to_geodetic(e, n)
        x, y, _ = geodetic_to_enu(scenario, float(lat), float(lon), cfg.area.ground_alt_m)
        out.append([x, y])
    return out


def mission_origin(scenario) -> tuple[float, float, float]:
    """The mission's origin (area centre at ground) in the scenario's ENU frame (summary.json
    ``mission_origin_enu``)."""
    from tools.world import geodetic_to_enu

    m = scenario.mission_dict()
    centre = m.get("area", {}).get("centre", [scenario.origin.lat_deg, scenario.origin.lon_deg])
    ground = float(m.get("area", {}).get("ground_alt_m", scenario.origin.alt_m))
    return geodetic_to_enu(scenario, float(centre[0]), float(centre[1]), ground)


def _fence(scenario) -> dict:
    from sitl.params import Params

    try:
        p = Params(dict(scenario.uav.params))
        return {"enabled": bool(p["FENCE_ENABLE"]), "radius_m": float(p["FENCE_RADIUS"]),
                "alt_max_m": float(p["FENCE_ALT_MAX"]), "type": int(p["FENCE_TYPE"])}
    except (KeyError, ValueError):
        return {"enabled": False}


def scene(scenario) -> dict[str, Any]:
    """The static map of a scenario for the page (scenario ENU, m): ``area``, ``obstacles``, ``home``, ``fence``
    (keep-in circle about home), ``gnb`` (position and bearing from the area centre, degrees clockwise from north),
    ``ues`` (true positions at t = 0: the truth layer), ``planned`` (mission origin, then the area's perimeter, as
    the mission flies it), ``faults`` (the catalogue, for the fault buttons)."""
    from tools.faults import describe

    area = area_polygon(scenario)
    o = mission_origin(scenario)
    gx, gy, gz = (float(v) for v in scenario.gnb.position)
    home = [float(v) for v in scenario.uav.home]
    planned = [home[:2], [o[0], o[1]], *area, *area[:1]] if area else [home[:2], [o[0], o[1]]]
    return {
        "v": 1,
        "name": scenario.name,
        "seed": scenario.seed,
        "area": area,
        "obstacles": [{"name": ob.name, "polygon": [list(map(float, p)) for p in ob.polygon],
                       "height_m": float(ob.height_m)} for ob in scenario.environment.obstacles],
        "home": home,
        "fence": _fence(scenario),
        "gnb": {"position": [gx, gy, gz], "bearing_deg": math.degrees(math.atan2(gx - o[0], gy - o[1])) % 360.0},
        "mission_origin": [o[0], o[1]],
        "ues": [{"id": u.id, "placement": u.placement, "position": [float(v) for v in u.position]}
                for u in scenario.ues],
        "planned": planned,
        "time_limit_s": float(scenario.time_limit_s),
        "faults": [{"fault": f["fault"], "doc": f["doc"], "instant": f["instant"],
                    "params": [p for p in f["params"] if p.get("required")]} for f in describe()],
    }


def gamma_layer(grid: Mapping[str, Any] | None, cells: Any, origin: Sequence[float]) -> dict[str, Any] | None:
    """A UE's γ map for the page (scenario ENU): the grid's south-west corner ``east0``/``north0`` moved from the
    mission frame by the mission origin ``origin`` (scenario ENU of the area centre), ``cell_m``, and ``cells``
    [[i, j, γ dB], …] (onboard.gamma_map); None without a grid or cells."""
    if not isinstance(grid, Mapping) or not isinstance(cells, list) or not cells:
        return None
    try:
        return {"east0": float(grid["east0"]) + origin[0], "north0": float(grid["north0"]) + origin[1],
                "cell_m": float(grid["cell_m"]), "cells": cells}
    except (KeyError, TypeError, ValueError):
        return None


def ue_entries(ues: Sequence[Mapping[str, Any]], to_enu: Callable[[Mapping[str, Any]], list[float] | None],
               gamma_grid: Mapping[str, Any] | None = None) -> list[dict[str, Any]]:
    """The page's UE rows from onboard's estimates: GCS telemetry ``ues`` (``id``, ``n``, ``gamma_map`` on the
    datagram's ``gamma_grid``) or ``UeEstimate.to_dict()`` rows (``ue_id``, ``n_measurements``); ``to_enu`` maps
    an estimate dict (lat/lon or mission east/north) to scenario ENU (``to_enu.origin``: the mission origin)."""
    out = []
    origin = getattr(to_enu, "origin", (0.0, 0.0))
    for u in ues or ():
        if not isinstance(u, Mapping):
            continue
        uid = str(u.get("id", u.get("ue_id", "?")))
        ms, pl = u.get("mean_shift"), u.get("path_loss")
        row = {"id": uid, "found": bool(u.get("found")), "n": int(u.get("n", u.get("n_measurements", 0)) or 0),
               "mean_shift": to_enu(ms) if isinstance(ms, Mapping) else None,
               "path_loss": to_enu(pl) if isinstance(pl, Mapping) else None,
               "ellipse": ellipse95(u.get("cov"))}
        gamma = gamma_layer(gamma_grid, u.get("gamma_map"), origin)
        if gamma is not None:
            row["gamma"] = gamma
        out.append(row)
    return out


def enu_mapper(scenario) -> Callable[[Mapping[str, Any]], list[float] | None]:
    """A function from an onboard estimate ({lat, lon} or mission {east, north}) to scenario ENU [e, n]."""
    from tools.world import geodetic_to_enu

    o = mission_origin(scenario)
    ground = float(scenario.mission_dict().get("area", {}).get("ground_alt_m", scenario.origin.alt_m))

    def to_enu(d: Mapping[str, Any]) -> list[float] | None:
        lat, lon = d.get("lat"), d.get("lon")
        if lat is not None and lon is not None:
            e, n, _ = geodetic_to_enu(scenario, float(lat), float(lon), ground)
            return [e, n]
        if d.get("east") is None or d.get("north") is None:
            return None
        return [float(d["east"]) + o[0], float(d["north"]) + o[1]]

    to_enu.origin = (float(o[0]), float(o[1]))
    return to_enu


class ViewState:
    """The live state of a run, written by feeders, read by the server (thread-safe; copies out).

    ``track`` and ``events`` only grow (bounded: the oldest are dropped, their indices stay unique), so a client
    asks for what it has not seen: :meth:`snapshot` (``track_from``, ``events_from``)."""

    def __init__(self, scene_: dict[str, Any]):
        self.scene = scene_
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self.seq = 0
        self.wall_ms = 0.0
        self.uav: dict[str, Any] | None = None
        self.status: dict[str, Any] = {"phase": "-", "sim_t": 0.0, "mission_t": None, "rtf": None, "battery": None,
                                       "mavlink": {"connected": False}, "gnss": None, "ended": False}
        self.ues: list[dict[str, Any]] = []
        self.truth: list[dict[str, Any]] = []
        self.ues_seq = 0  # bumped when ues or truth change: a stream sends them only then
        self.target: list[float] | None = None
        self._track: list[list[float]] = []
        self._track0 = 0  # index of _track[0]
        self._events: list[dict[str, Any]] = []
        self._events0 = 0

    # -- writers -------------------------------------------------------------------------------------------------
    def update(self, *, uav: dict | None = None, status: Mapping[str, Any] | None = None,
               ues: list | None = None, truth: list | None = None, target: list | None = None) -> None:
        """Replace what is given; the UAV's position extends the track; stamps the update's wall time."""
        with self._lock:
            if uav is not None:
                self.uav = uav
                last = self._track[-1] if self._track else None
                p = [round(uav["t"], 2), round(uav["east"], 2), round(uav["north"], 2)]
                if (last is None or math.hypot(p[1] - last[1], p[2] - last[2]) >= TRACK_MIN_STEP_M
                        or p[0] - last[0] >= TRACK_MIN_DT_S):
                    self._track.append(p)
                    if len(self._track) > TRACK_MAX:
                        drop = len(self._track) - TRACK_MAX
                        del self._track[:drop]
                        self._track0 += drop
            if status:
                self.status = {**self.status, **status}
            if ues is not None and ues != self.ues:
                self.ues = ues
                self.ues_seq += 1
            if truth is not None and truth != self.truth:
                self.truth = truth
                self.ues_seq += 1
            if target is not None:
                self.target = target
            self.seq += 1
            self.wall_ms = time.time() * 1000.0
            self._changed.notify_all()

    def add_event(self, entry: Mapping[str, Any]) -> None:
        """One timeline entry ({t, kind, name, source, detail})."""
        with self._lock:
            self._events.append({**entry, "wall_ms": time.time() * 1000.0})
            if len(self._events) > EVENTS_MAX:
                drop = len(self._events) - EVENTS_MAX
                del self._events[:drop]
                self._events0 += drop
            self.seq += 1
            self._changed.notify_all()

    def wait_newer(self, seq: int, timeout: float) -> int:
        """Wait (at most ``timeout`` s) until the state is newer than ``seq``; returns the current seq."""
        with self._changed:
            if self.seq <= seq:
                self._changed.wait(timeout)
            return self.seq

    # -- reader --------------------------------------------------------------------------------------------------
    def snapshot(self, track_from: int = 0, events_from: int = 0, ues_seq: int | None = None) -> dict[str, Any]:
        """The state as one JSON-able message, with the track points and timeline entries from the given indices
        (``track_next``/``events_next``: where the next call starts); ``ues`` and ``truth`` only when they changed
        since ``ues_seq`` (None: always; ``ues_seq`` in the message: the next call's)."""
        with self._lock:
            ti = max(0, track_from - self._track0)
            ei = max(0, events_from - self._events0)
            out = {"type": "state", "seq": self.seq, "wall_ms": self.wall_ms, "uav": self.uav,
                   "status": dict(self.status), "ues_seq": self.ues_seq,
                   "target": self.target, "track": self._track[ti:], "track_next": self._track0 + len(self._track),
                   "events": self._events[ei:], "events_next": self._events0 + len(self._events)}
            if ues_seq is None or ues_seq != self.ues_seq:
                out["ues"], out["truth"] = list(self.ues), list(self.truth)
            return out
