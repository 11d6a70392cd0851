"""The mission's report to ground stations in standard MAVLink (docs/mission.md, "Ground-station telemetry in
MAVLink").

Sent by the onboard computer (sysid 1, compid 191) on its MAVLink link; a router (mavlink-router, MAVProxy, the
harness's) shows them to every ground station. Stock MAVProxy prints STATUSTEXT and shows NAMED_VALUE_* in its
``graph``/status views; QGroundControl shows STATUSTEXT in its message panel and NAMED_VALUE_* in the MAVLink
Inspector (and can plot them).

* STATUSTEXT (``SRS: …``, ≤ 50 characters, ArduPilot's severities: info for phase changes and UE news, notice or
  warning for pause/resume/take-over, error for abort): given by the mission (``Mission.on_text``), the SDR watch
  and this module (UE found, estimate updates at most every :data:`ESTIMATE_TEXT_S` per UE, the final estimates).
* NAMED_VALUE_INT / NAMED_VALUE_FLOAT every ``period_s`` (1 s of vehicle time): ``SRS_PHASE`` (index in
  ``onboard.mission.PHASES``), ``SRS_PROG`` (%), ``SRS_FOUND``, ``SRS_PAUSE`` (0/1); then one found UE's block in
  turn (UE k = its 1-based place in mission.toml's ``[[ue]]`` list): ``Uk_LAT``, ``Uk_LON`` (degE7, int), ``Uk_N``
  (measurements, int), and when the physics estimator has a covariance ``Uk_A95``, ``Uk_B95`` (95 % error ellipse
  semi-axes, m) and ``Uk_ORI`` (its major axis, degrees clockwise from north, 0…180).
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav

__all__ = ["CHI2_95_2DOF", "ESTIMATE_TEXT_S", "MavlinkReporter", "error_ellipse"]

CHI2_95_2DOF = 5.991464547107979  # χ²₂(0.95): the 95 % ellipse of a 2-D Gaussian is xᵀC⁻¹x ≤ 5.99
ESTIMATE_TEXT_S = 30.0  # at most one estimate STATUSTEXT per UE this often (vehicle time)
ESTIMATE_TEXT_MOVE_M = 1.0  # … and only when it moved at least this far since the last one


def error_ellipse(cov) -> tuple[float, float, float] | None:
    """95 % error ellipse of a 2×2 east/north covariance (m²): (semi-major m, semi-minor m, orientation deg).

    Orientation: the major axis' bearing, degrees clockwise from north, in [0, 180). None when ``cov`` is None or
    not finite.
    """
    if cov is None:
        return None
    c = np.asarray(cov, float)
    if c.shape != (2, 2) or not np.all(np.isfinite(c)):
        return None
    w, vec = np.linalg.eigh(0.5 * (c + c.T))
    w = np.clip(w, 0.0, None)
    major = vec[:, 1]  # east, north of the largest eigenvalue
    bearing = math.degrees(math.atan2(major[0], major[1])) % 180.0
    return math.sqrt(CHI2_95_2DOF * w[1]), math.sqrt(CHI2_95_2DOF * w[0]), bearing


def _name(s: str) -> bytes:
    return s.encode()[:10]


class MavlinkReporter:
    """STATUSTEXT and NAMED_VALUE_* for ground stations, sent through ``vehicle.send``.

    Parameters
    ----------
    vehicle : onboard.vehicle.Vehicle (its ``send`` and ``time_s``)
    mission : onboard.mission.Mission (phase, progress, paused, final estimates)
    localiser : onboard.localise.Localiser (``latest()``: no computation here)
    config : MissionConfig (UE order, area for lat/lon)
    period_s : NAMED_VALUE period, s of vehicle time
    """

    def __init__(self, vehicle, mission, localiser, config, period_s: float = 1.0):
        from onboard.mission import PHASES

        self.v, self.m, self.loc, self.cfg = vehicle, mission, localiser, config
        self.period_s = period_s
        self._phases = PHASES
        self.index = {u.ue_id: k + 1 for k, u in enumerate(config.ues)}
        self._last: float | None = None
        self._rr = 0
        self._found: set[str] = set()
        self._texted: dict[str, tuple[float, tuple[float, float]]] = {}
        self._final_sent = False
        self._cache: dict[str, tuple] = {}
        self.n_sent = 0

    def _tb(self) -> int:
        return 0 if self.v.time_s is None else int(self.v.time_s * 1000) & 0xFFFFFFFF

    def text(self, severity: int, text: str) -> None:
        """One STATUSTEXT (cut to 50 bytes)."""
        self.v.send(mav.MAVLink_statustext_message(int(severity), text.encode()[:50], 0, 0))
        self.n_sent += 1

    def _int(self, name: str, value: int) -> None:
        self.v.send(mav.MAVLink_named_value_int_message(self._tb(), _name(name), int(value)))
        self.n_sent += 1

    def _float(self, name: str, value: float) -> None:
        self.v.send(mav.MAVLink_named_value_float_message(self._tb(), _name(name), float(value)))
        self.n_sent += 1

    def service(self, now: float | None) -> None:
        """Once per turn: the NAMED_VALUEs when due, UE news as STATUSTEXT."""
        if now is None or self.v.target_system is None:
            return
        if self._last is not None and 0 <= now - self._last < self.period_s:
            return
        self._last = now
        m = self.m
        ests = m.estimates if m.final else self.loc.latest()
        found = [u for u, e in ests.items() if e.found and e.position is not None]
        self._news(now, ests, found)
        self._int("SRS_PHASE", self._phases.index(m.phase))
        self._float("SRS_PROG", round(m.progress(), 1))
        self._int("SRS_FOUND", len(found))
        self._int("SRS_PAUSE", int(m.paused))
        if found:
            self._rr %= len(found)
            self._ue(found[self._rr], ests[found[self._rr]])
            self._rr += 1

    def _derived(self, uid: str, e) -> tuple[float, float, tuple | None]:
        """lat, lon and the 95 % ellipse of an estimate, cached until the estimate changes (pymap3d is slow)."""
        c = self._cache.get(uid)
        if c is None or c[0] is not e:
            lat, lon = self.cfg.area.to_geodetic(*e.position)
            c = self._cache[uid] = (e, float(lat), float(lon), error_ellipse(e.cov))
        return c[1], c[2], c[3]

    def _ue(self, uid: str, e) -> None:
        k = self.index[uid]
        lat, lon, ell = self._derived(uid, e)
        self._int(f"U{k}_LAT", round(lat * 1e7))
        self._int(f"U{k}_LON", round(lon * 1e7))
        self._int(f"U{k}_N", e.n_measurements)
        if ell is not None:
            self._float(f"U{k}_A95", ell[0])
            self._float(f"U{k}_B95", ell[1])
            self._float(f"U{k}_ORI", ell[2])

    def _news(self, now: float, ests: dict, found: list[str]) -> None:
        for uid in found:
            k = self.index[uid]
            if uid not in self._found:
                self._found.add(uid)
                self.text(6, f"SRS: U{k} {uid} found ({ests[uid].n_measurements} meas)")
        final = self.m.final and not self._final_sent
        for uid in found:
            e = ests[uid]
            last = self._texted.get(uid)
            if last is None:
                due = True
            else:
                moved = math.hypot(e.position[0] - last[1][0], e.position[1] - last[1][1])
                due = now - last[0] >= ESTIMATE_TEXT_S and moved >= ESTIMATE_TEXT_MOVE_M
            if final or due:
                self._texted[uid] = (now, tuple(e.position))
                lat, lon, ell = self._derived(uid, e)
                size = f" {ell[0]:.1f}m" if ell is not None else ""
                word = "final " if final else ""
                self.text(6, f"SRS: U{self.index[uid]} {word}{lat:.6f},{lon:.6f}{size}")
        if final:
            self._final_sent = True
        elif not self.m.final:
            self._final_sent = False  # the search was resumed: its end will be reported again
