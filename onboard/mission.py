"""The mission state machine (paper §IV-E): arm, take off, centre, perimeter scan, initial estimates, per-UE
hexagonal refinement with waypoints that follow the estimate, final estimates, return to launch, land.

One :meth:`Mission.step` per turn of the flight loop, in vehicle time. It never waits for a reply: it sends,
and checks on later turns what the vehicle answered (COMMAND_ACK, HEARTBEAT mode and armed state) or whether
the command timed out (retried by ``Vehicle.service``). Robustness (issue #6): a UE never heard is reported
missing and skipped; lost SDR buffers only mean fewer measurements; over a MAVLink outage the mission holds
(the autopilot keeps its last GUIDED target) and resumes when telemetry returns; low battery, the mission time
limit, or the autopilot switching to RTL/LAND on its own end the search with the estimates collected so far.
A pilot switching to another mode (LOITER, …) pauses the mission until GUIDED returns.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

__all__ = ["FLIGHT_PHASES", "PHASES", "Mission", "hexagon"]

PHASES = (
    "INIT", "WAIT_GNSS", "GUIDED", "ARM", "TAKEOFF", "CENTRE", "PERIMETER", "INITIAL", "REFINE", "REPORT", "RTL",
    "DONE", "ABORTED",
)  # fmt: skip
FLIGHT_PHASES = ("TAKEOFF", "CENTRE", "PERIMETER", "INITIAL", "REFINE")
COLLECT_PHASES = ("CENTRE", "PERIMETER", "INITIAL", "REFINE")
RETRY_S = 2.0


def hexagon(centre, radius: float, theta0: float, k: int) -> tuple[float, float]:
    """Vertex k of the refinement hexagon: centre + radius·(cos, sin)(θ₀ + k·60°)."""
    a = theta0 + k * math.pi / 3
    return (centre[0] + radius * math.cos(a), centre[1] + radius * math.sin(a))


class Mission:
    """The §IV-E workflow over a :class:`onboard.vehicle.Vehicle` and a :class:`onboard.localise.Localiser`.

    Attributes
    ----------
    phase : one of :data:`PHASES`
    estimates : dict ue_id → UeEstimate (the latest computed); ``final`` once REPORT has run
    missing : UE ids never heard (reported missing)
    reason : why the search ended (``complete``, ``low battery``, ``time limit``, ``autopilot RTL`` …)
    """

    def __init__(self, config, vehicle, localiser, on_phase: Callable | None = None, on_event: Callable | None = None):
        self.cfg = config
        self.v = vehicle
        self.loc = localiser
        self.on_phase = on_phase
        self.on_event = on_event
        self.phase = "INIT"
        self.phase_t: float | None = None
        self.t_start: float | None = None
        self.t_armed: float | None = None
        self.t_done: float | None = None
        self.estimates: dict = {}
        self.final = False
        self.missing: list[str] = []
        self.reason = ""
        self.paused = False
        self.target: tuple[float, float] | None = None
        self._target_sent: tuple[float, float, float] | None = None  # (e, n, t)
        self._waypoints: list[tuple[float, float]] = []
        self._queue: list[str] = []
        self._refined: list[str] = []
        self._hex_centres: dict[str, tuple[float, float]] = {}  # refined UE → its hexagon's last centre (m)
        self._retried_missing = False
        self.refining: str | None = None
        self._k = 0
        self._theta0 = 0.0
        self._hex_centre: tuple[float, float] | None = None
        self._last_update: float | None = None
        self._sent: dict[str, float] = {}
        self.refine_log: list[tuple[str, float, float]] = []  # (ue, t_start, t_end)

    # ---------------------------------------------------------------------------------------------------------
    @property
    def collecting(self) -> bool:
        """Measurements are being collected for localisation (airborne at mission altitude)."""
        return self.phase in COLLECT_PHASES

    @property
    def done(self) -> bool:
        return self.phase in ("DONE", "ABORTED")

    def _event(self, msg: str, level: str = "info") -> None:
        if self.on_event is not None:
            self.on_event(msg, level)

    def _go(self, phase: str, now: float) -> None:
        prev, self.phase, self.phase_t = self.phase, phase, now
        if self.on_phase is not None:
            self.on_phase(prev, phase, now)

    def _due(self, key: str, now: float, every: float = RETRY_S) -> bool:
        last = self._sent.get(key)
        if last is None or now - last >= every or now < last:
            self._sent[key] = now
            return True
        return False

    def _goto(self, e: float, n: float, now: float) -> None:
        self.target = (e, n)
        s = self._target_sent
        if s is None or math.hypot(e - s[0], n - s[1]) > 0.5 or now - s[2] >= RETRY_S or now < s[2]:
            self.v.goto(e, n, self.cfg.flight.altitude_m)
            self._target_sent = (e, n, now)

    def _reached(self, e: float, n: float) -> bool:
        if self.v.enu is None:
            return False
        x, y, u = self.v.enu
        return (
            math.hypot(x - e, y - n) <= self.cfg.flight.acceptance_radius_m
            and abs(u - self.cfg.flight.altitude_m) <= max(2.0, self.cfg.flight.acceptance_radius_m)
        )

    # ---------------------------------------------------------------------------------------------------------
    def step(self, now: float | None, link_ok: bool = True) -> None:
        """Advance by one turn at onboard time ``now`` (vehicle time, s; None before telemetry)."""
        if now is None or self.done:
            return
        if self.t_start is None:
            self.t_start = now
            self.phase_t = now
        if not link_ok:
            return  # hold: nothing we could send would arrive, telemetry is stale
        getattr(self, "_" + self.phase.lower())(now)
        if self.phase in FLIGHT_PHASES:
            self._safety(now)

    def _safety(self, now: float) -> None:
        v, s = self.v, self.cfg.safety
        mode = v.mode
        if mode in ("RTL", "LAND") and self.phase != "TAKEOFF":
            self._event(f"autopilot switched to {mode}: ending the search")
            self._finish(now, f"autopilot {mode}", rtl=False)
            return
        if self.phase != "TAKEOFF":
            self.paused = mode != "GUIDED"
        low = (v.battery_pct is not None and v.battery_pct <= s.battery_rtl_percent) or (
            s.battery_rtl_voltage_v > 0 and v.voltage_v is not None and v.voltage_v <= s.battery_rtl_voltage_v
        )
        if low:
            self._event(f"low battery ({v.battery_pct} %, {v.voltage_v} V): returning home", "warning")
            self._finish(now, "low battery")
            return
        if self.t_armed is not None and now - self.t_armed > self.cfg.flight.max_mission_s:
            self._event("mission time limit reached: returning home", "warning")
            self._finish(now, "time limit")

    def _finish(self, now: float, reason: str, rtl: bool = True) -> None:
        self.reason = reason
        self._report(now)
        if not rtl:
            self._go("RTL", now)
            self._sent["rtl"] = now  # the autopilot is already coming home

    # --- phases -----------------------------------------------------------------------------------------------
    def _init(self, now):
        if self.v.heartbeat_seen:
            self._go("WAIT_GNSS", now)

    def _wait_gnss(self, now):
        if self.v.position_ready:
            self._event(f"position ready (fix {self.v.fix_type}, {self.v.satellites} satellites)")
            self._go("GUIDED", now)
        elif now - self.phase_t > self.cfg.flight.arm_timeout_s:
            self._abort(now, "no GNSS position")

    def _guided(self, now):
        if self.v.mode == "GUIDED" or ("mode" in self._sent and self.v.command_status(176) == "accepted"):
            self._go("ARM", now)
        elif now - self.phase_t > self.cfg.flight.arm_timeout_s:
            self._abort(now, "autopilot refused GUIDED")
        elif self._due("mode", now):
            self.v.set_mode("GUIDED", now)

    def _arm(self, now):
        v = self.v
        if v.mode != "GUIDED" and v.mode is not None and now - self.phase_t > 2.5:
            self._sent.pop("mode", None)
            self._go("GUIDED", now)
            return
        if v.armed or v.command_status(400) == "accepted":
            self.t_armed = now
            self._go("TAKEOFF", now)
            v.takeoff(self.cfg.flight.altitude_m, now)
            self._sent["takeoff"] = now
            return
        if now - self.phase_t > self.cfg.flight.arm_timeout_s:
            self._abort(now, "arming refused: " + (v.statustext[-1] if v.statustext else "no reason given"))
            return
        st = v.command_status(400)
        if st in (None, "denied", "temporarily_rejected", "failed", "timeout", "unsupported") and self._due("arm", now):
            v.arm(now)

    def _takeoff(self, now):
        v, f = self.v, self.cfg.flight
        if not v.armed and v.command_status(22) != "pending" and now - self.phase_t > 3.0:
            self._event("disarmed before take-off: arming again", "warning")
            self._go("ARM", now)
            return
        if v.rel_alt >= f.altitude_m - max(1.0, 0.05 * f.altitude_m):
            v.change_speed(f.speed_m_s, now)
            self._go("CENTRE", now)
            self._goto(0.0, 0.0, now)
            return
        if now - self.phase_t > f.takeoff_timeout_s:
            self._event("take-off timed out", "error")
            self._finish(now, "take-off timeout")
            return
        failed = v.command_status(22) in ("denied", "temporarily_rejected", "failed", "timeout")
        if failed and self._due("takeoff", now):
            v.takeoff(f.altitude_m, now)

    def _centre(self, now):
        if self.paused:
            return
        if self._reached(0.0, 0.0):
            poly = self.cfg.area.polygon_enu
            e, n = self.v.enu[:2]
            i0 = int(np.argmin([math.hypot(p[0] - e, p[1] - n) for p in poly]))
            self._waypoints = [poly[(i0 + k) % len(poly)] for k in range(len(poly) + 1)]
            self._event(f"perimeter scan: {len(poly)} vertices")
            self._go("PERIMETER", now)
            self._goto(*self._waypoints[0], now)
        else:
            self._goto(0.0, 0.0, now)

    def _perimeter(self, now):
        if self.paused:
            return
        while self._waypoints and self._reached(*self._waypoints[0]):
            self._waypoints.pop(0)
        if self._waypoints:
            self._goto(*self._waypoints[0], now)
        else:
            self._go("INITIAL", now)
            self._initial(now)

    def _initial(self, now):
        self.estimates = self.loc.estimates(now)
        found = [u for u, e in self.estimates.items() if e.found]
        self.missing = [u for u, e in self.estimates.items() if not e.found]
        self._event(f"initial estimates: {len(found)} found, missing: {', '.join(self.missing) or 'none'}")
        self._queue = found
        self._next_ue(now)

    def _next_ue(self, now):
        if self.refining is not None:
            self._refined.append(self.refining)
            self.refine_log.append((self.refining, self._refine_t0, now))
            self._hex_centres[self.refining] = tuple(self._hex_centre)
            self.refining = None
        if not self._queue and not self._retried_missing:
            self._retried_missing = True
            ests = self.loc.estimates(now)
            late = [u for u in self.missing if ests[u].found]
            if late:
                self._event(f"heard during refinement: {', '.join(late)}")
                self._queue = late
        if not self._queue or self.cfg.refine.laps == 0:
            self._finish(now, "complete")
            return
        e, n = self.v.enu[:2]

        steer_fit = self.cfg.localise.steer == "path_loss"

        def dist(u):
            p = self.loc.estimate(u, now, fit=steer_fit).position
            return math.hypot(p[0] - e, p[1] - n)

        self._queue.sort(key=dist)
        u = self._queue.pop(0)
        shared = self._shared_hexagon(u, now, steer_fit)
        if shared is not None:  # every UE is heard at every capture: the hexagon flown there refined this one too
            v, d = shared
            self._event(f"{u} shares the refinement of {v} ({d:.1f} m from its centre)")
            self._refined.append(u)
            self.refine_log.append((u, now, now))
            self._next_ue(now)
            return
        self.refining = u
        self._refine_t0 = now
        self._hex_centre = self.loc.estimate(u, now, fit=steer_fit).position
        self._theta0 = math.atan2(n - self._hex_centre[1], e - self._hex_centre[0])
        self._k = 0
        self._last_update = now
        self._event(f"refining {u} around ({self._hex_centre[0]:.1f}, {self._hex_centre[1]:.1f}) m")
        if self.phase != "REFINE":
            self._go("REFINE", now)
        self._goto(*hexagon(self._hex_centre, self.cfg.refine.radius_m, self._theta0, self._k), now)

    def _shared_hexagon(self, u: str, now: float, steer_fit: bool) -> tuple[str, float] | None:
        """The refined UE (and the distance, m) whose last hexagon centre lies within ``refine.share_m`` of u's
        estimate, or None (also when sharing is off)."""
        share = self.cfg.refine.share_m
        if share <= 0:
            return None
        p = self.loc.estimate(u, now, fit=steer_fit).position
        near = [(v, math.hypot(p[0] - c[0], p[1] - c[1])) for v, c in self._hex_centres.items()]
        near = [vd for vd in near if vd[1] <= share]
        return min(near, key=lambda vd: vd[1]) if near else None

    def _refine(self, now):
        if self.paused:
            return
        r = self.cfg.refine
        u = self.refining
        wp = hexagon(self._hex_centre, r.radius_m, self._theta0, self._k)
        reached = self._reached(*wp)
        if reached or now - self._last_update >= r.update_period_s:
            est = self.loc.estimate(u, now, fit=self.cfg.localise.steer == "path_loss")
            if est.position is not None:
                self._hex_centre = est.position  # the pattern follows the estimate
            self._last_update = now
        if reached:
            self._k += 1
            if self._k > 6 * r.laps:
                self._next_ue(now)
                return
        if now - self._refine_t0 > r.timeout_s:
            self._event(f"refinement of {u} timed out", "warning")
            self._next_ue(now)
            return
        self._goto(*hexagon(self._hex_centre, r.radius_m, self._theta0, self._k), now)

    def _report(self, now):
        self.estimates = self.loc.estimates(now, final=True)
        self.missing = [u for u, e in self.estimates.items() if not e.found]
        self.final = True
        if self.refining is not None:
            self.refine_log.append((self.refining, self._refine_t0, now))
            self.refining = None
        self._go("REPORT", now)
        self._go("RTL", now)
        self.v.set_mode("RTL", now)
        self._sent["rtl"] = now

    def _rtl(self, now):
        v = self.v
        if not v.armed and (v.mode in ("RTL", "LAND") or v.rel_alt < 1.0 or now - self.phase_t > 5.0):
            self.t_done = now
            self._event("landed and disarmed")
            self._go("DONE", now)
            return
        if v.mode not in ("RTL", "LAND") and v.armed and self._due("rtl", now):
            v.set_mode("RTL", now)

    def _abort(self, now, why: str):
        self.reason = why
        self._event(f"mission aborted: {why}", "error")
        self.estimates = self.loc.estimates(now, final=True)
        self.missing = [u for u, e in self.estimates.items() if not e.found]
        self.t_done = now
        self._go("ABORTED", now)

    # unreachable by construction but keeps getattr total
    def _report_phase(self, now):  # pragma: no cover
        pass

    def _done(self, now):  # pragma: no cover
        pass

    def _aborted(self, now):  # pragma: no cover
        pass
