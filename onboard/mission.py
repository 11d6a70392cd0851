"""The mission state machine (paper §IV-E): arm, take off, centre, perimeter scan, initial estimates, per-UE
hexagonal refinement with waypoints that follow the estimate, final estimates, return to launch, land.

One :meth:`Mission.step` per turn of the flight loop, in vehicle time. It never waits for a reply: it sends,
and checks on later turns what the vehicle answered (COMMAND_ACK, HEARTBEAT mode and armed state) or whether
the command timed out (retried by ``Vehicle.service``). Robustness (issue #6): a UE never heard is reported
missing and skipped; lost SDR buffers only mean fewer measurements; over a MAVLink outage the mission holds
(the autopilot keeps its last GUIDED target) and resumes when telemetry returns; low battery, the mission time
limit or a lost SDR end the search with the estimates collected so far.

Operator authority (issue #13, :mod:`onboard.operator`): a mode the mission did not command pauses it, at any
phase (before arming it then neither arms nor takes off); an RTL or LAND it did not command (the operator's or
an autopilot failsafe's) ends the search (reason ``operator RTL`` / ``operator LAND``); nothing is re-commanded
while paused; MAV_CMD_DO_PAUSE_CONTINUE addressed to us pauses (param1 0: one position target where the vehicle
is, then nothing) and resumes (param1 1: the mission sets GUIDED itself and goes on where it was, also after an
operator RTL while still airborne with the battery above ``safety.battery_rtl_percent``). Every timer counts the
mission clock (``Authority.active_s``), frozen while paused. After a disarm the mission never loops re-arming: at
most :data:`onboard.operator.MAX_REARM` re-arms after an autopilot disarm on the ground before take-off, none
after an operator's or a failsafe's.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from onboard.operator import MAX_REARM, SEVERITY, Authority, OperatorAuthority

__all__ = ["FLIGHT_PHASES", "PHASES", "PREFLIGHT_PHASES", "Mission", "hexagon"]

PHASES = (
    "INIT", "WAIT_GNSS", "GUIDED", "ARM", "TAKEOFF", "CENTRE", "PERIMETER", "INITIAL", "REFINE", "REPORT", "RTL",
    "DONE", "ABORTED",
)  # fmt: skip
FLIGHT_PHASES = ("TAKEOFF", "CENTRE", "PERIMETER", "INITIAL", "REFINE")
PREFLIGHT_PHASES = ("INIT", "WAIT_GNSS", "GUIDED", "ARM")
COLLECT_PHASES = ("CENTRE", "PERIMETER", "INITIAL", "REFINE")
RETRY_S = 2.0


def hexagon(centre, radius: float, theta0: float, k: int) -> tuple[float, float]:
    """Vertex k of the refinement hexagon: centre + radius·(cos, sin)(θ₀ + k·60°)."""
    a = theta0 + k * math.pi / 3
    return (centre[0] + radius * math.cos(a), centre[1] + radius * math.sin(a))


class Mission(OperatorAuthority):
    """The §IV-E workflow over a :class:`onboard.vehicle.Vehicle` and a :class:`onboard.localise.Localiser`.

    Attributes
    ----------
    phase : one of :data:`PHASES`
    estimates : dict ue_id → UeEstimate (the latest computed); ``final`` once REPORT has run
    missing : UE ids never heard (reported missing)
    reason : why the search ended (``complete``, ``low battery``, ``time limit``, ``operator RTL``, ``SDR lost`` …)
    auth : :class:`onboard.operator.Authority` (pause state, the mission clock, the operator actions)
    timeline : ``{t, event, phase, detail}`` per phase change, pause, resume and end of the search (vehicle time)
    mt : the mission clock (s of unpaused vehicle time): what every timer counts

    Callbacks: ``on_phase(prev, phase, t)``, ``on_event(message, level)`` (the log), ``on_text(severity, text)``
    (STATUSTEXT for the ground station, ≤ 50 characters), ``on_operator(action dict)``.
    """

    def __init__(self, config, vehicle, localiser, on_phase: Callable | None = None, on_event: Callable | None = None,
                 on_text: Callable | None = None, on_operator: Callable | None = None):  # fmt: skip
        self.cfg = config
        self.v = vehicle
        self.loc = localiser
        self.on_phase = on_phase
        self.on_event = on_event
        self.on_text = on_text
        self.auth = Authority(on_action=on_operator)
        self.phase = "INIT"
        self.phase_t: float | None = None
        self.phase_mt = 0.0
        self.mt = 0.0
        self.t_start: float | None = None
        self.t_armed: float | None = None
        self.armed_mt: float | None = None
        self.t_done: float | None = None
        self.estimates: dict = {}
        self.final = False
        self.missing: list[str] = []
        self.reason = ""
        self.timeline: list[dict] = []
        self.target: tuple[float, float] | None = None
        self._target_sent: tuple[float, float, float] | None = None  # (e, n, t)
        self._waypoints: list[tuple[float, float]] = []
        self._n_waypoints = 0
        self._queue: list[str] = []
        self._refined: list[str] = []
        self._hex_centres: dict[str, tuple[float, float]] = {}  # refined UE → its hexagon's last centre (m)
        self._retried_missing = False
        self.refining: str | None = None
        self._k = 0
        self._theta0 = 0.0
        self._hex_centre: tuple[float, float] | None = None
        self._lap_centre: tuple[float, float] | None = None  # the centre when the current lap began (refine.until)
        self._last_update: float | None = None
        self._sent: dict[str, float] = {}
        self.refine_log: list[tuple[str, float, float]] = []  # (ue, t_start, t_end)
        self._hex_t0: float | None = None
        self._airborne = False  # armed and above 1 m at some point
        self._rearms = 0
        self._resume_phase: str | None = None  # the phase an operator RTL/LAND cut short (resumable)
        self._cut: str | None = None  # the UE whose refinement it cut short
        self._climb_by_goto = False  # resumed during take-off: climb with a position target

    # ---------------------------------------------------------------------------------------------------------
    @property
    def collecting(self) -> bool:
        """Measurements are being collected for localisation (airborne at mission altitude)."""
        return self.phase in COLLECT_PHASES

    @property
    def done(self) -> bool:
        return self.phase in ("DONE", "ABORTED")

    @property
    def paused(self) -> bool:
        return self.auth.paused

    def progress(self) -> float:
        """Rough mission progress, %: 0–5 before take-off and climbing, 5–10 to the centre, 10–40 the perimeter
        (vertices reached), 40–95 the refinement (UEs done plus the current hexagon's vertices), 95 on the way home,
        100 done."""
        p = self.phase
        if p in ("DONE", "ABORTED"):
            return 100.0
        if p in ("REPORT", "RTL"):
            return 95.0
        if p == "REFINE":
            total = max(1, len(self._refined) + len(self._queue) + (self.refining is not None))
            laps = self.cfg.refine.laps
            if self.cfg.refine.until == "converged":  # at least one lap more than closed so far
                laps = min(laps, max(1, (self._k - 1) // 6 + 1))
            part = self._k / max(1, 6 * laps) if self.refining is not None else 0.0
            return 40.0 + 55.0 * min(1.0, (len(self._refined) + part) / total)
        if p == "PERIMETER":
            n = max(1, self._n_waypoints)
            return 10.0 + 30.0 * (n - len(self._waypoints)) / n
        if p in ("CENTRE", "INITIAL"):
            return 5.0 if p == "CENTRE" else 40.0
        return 5.0 * PHASES.index(p) / PHASES.index("CENTRE")

    def _event(self, msg: str, level: str = "info") -> None:
        if self.on_event is not None:
            self.on_event(msg, level)

    def _text(self, severity: str, text: str) -> None:
        """A STATUSTEXT for the ground station (``SRS: `` + text, cut to 50 characters)."""
        if self.on_text is not None:
            self.on_text(SEVERITY[severity], ("SRS: " + text)[:50])

    def _mark(self, now: float, event: str, detail: str = "") -> None:
        self.timeline.append({"t": now, "event": event, "phase": self.phase, "detail": detail})

    def _go(self, phase: str, now: float) -> None:
        prev, self.phase, self.phase_t, self.phase_mt = self.phase, phase, now, self.mt
        self._mark(now, "phase", self.reason if phase in ("RTL", "DONE", "ABORTED") else "")
        if phase == "RTL":
            self._text("info" if self.reason == "complete" else "warning", f"RTL ({self.reason})")
        elif phase == "ABORTED":
            self._text("error", f"ABORTED: {self.reason}")
        elif phase == "DONE":
            n = sum(1 for e in self.estimates.values() if e.found)
            self._text("info", f"DONE, {n}/{len(self.cfg.ues)} found ({self.reason})")
        elif phase != "REPORT":
            self._text("info", phase)
        if self.on_phase is not None:
            self.on_phase(prev, phase, now)

    def _due(self, key: str, now: float, every: float = RETRY_S) -> bool:
        last = self._sent.get(key)
        if last is None or now - last >= every or now < last:
            self._sent[key] = now
            return True
        return False

    def _set_mode(self, mode: str, now: float) -> None:
        self.auth.commanded(mode)
        self.v.set_mode(mode, now)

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
        self.mt = self.auth.tick(now)
        if self.v.armed and self.v.rel_alt > 1.0:
            self._airborne = True
        self._operator(now)
        if self.done or not link_ok:
            return  # over; or hold: nothing we could send would arrive, telemetry is stale
        if self.paused:
            self._while_paused(now)
            return
        getattr(self, "_" + self.phase.lower())(now)
        if self.phase in FLIGHT_PHASES:
            self._safety(now)

    def _safety(self, now: float) -> None:
        v, s = self.v, self.cfg.safety
        if self._airborne and not v.armed:
            self._event("disarmed in flight (operator or failsafe)", "error")
            self._finish(now, "disarmed by operator or failsafe", rtl=False)
            self._landed(now)
            return
        if v.mode != "GUIDED" and v.mode is not None and self._due("mode", now, 5.0):
            self._set_mode("GUIDED", now)  # after a resume, until the autopilot has taken it
        low = (v.battery_pct is not None and v.battery_pct <= s.battery_rtl_percent) or (
            s.battery_rtl_voltage_v > 0 and v.voltage_v is not None and v.voltage_v <= s.battery_rtl_voltage_v
        )
        if low:
            self._event(f"low battery ({v.battery_pct} %, {v.voltage_v} V): returning home", "warning")
            self._finish(now, "low battery")
            return
        if self.armed_mt is not None and self.mt - self.armed_mt > self.cfg.flight.max_mission_s:
            self._event("mission time limit reached: returning home", "warning")
            self._finish(now, "time limit")

    def sdr_lost(self, now: float, why: str = "SDR lost") -> None:
        """The SDR has not worked for ``safety.sdr_lost_s``: end the search (RTL), or abort before take-off."""
        if self.done or self.phase in ("REPORT", "RTL") or self.paused:
            return  # over, already going home, or the operator's (acted on when resumed)
        if self.phase in PREFLIGHT_PHASES:
            self._abort(now, why)
        else:
            self._event(f"{why}: returning home", "error")
            self._finish(now, why)

    def _finish(self, now: float, reason: str, rtl: bool = True) -> None:
        self.reason = reason
        self._report(now, rtl)

    def _landed(self, now: float) -> None:
        self.t_done = now
        self._event("landed and disarmed")
        self._go("DONE", now)

    # --- phases -----------------------------------------------------------------------------------------------
    def _init(self, now):
        if self.v.heartbeat_seen:
            self._go("WAIT_GNSS", now)
            if self.v.armed:  # started beside a vehicle already armed (flying?): it is the pilot's until resumed
                self._pause(now, f"vehicle armed in {self.v.mode} at start", "warning")

    def _wait_gnss(self, now):
        if self.v.position_ready:
            self._event(f"position ready (fix {self.v.fix_type}, {self.v.satellites} satellites)")
            self._go("GUIDED", now)
        elif self.mt - self.phase_mt > self.cfg.flight.arm_timeout_s:
            self._abort(now, "no GNSS position")

    def _guided(self, now):
        if self.v.mode == "GUIDED" or ("mode" in self._sent and self.v.command_status(176) == "accepted"):
            self._go("ARM", now)
        elif self.mt - self.phase_mt > self.cfg.flight.arm_timeout_s:
            self._abort(now, "autopilot refused GUIDED")
        elif self._due("mode", now):
            self._set_mode("GUIDED", now)

    def _arm(self, now):
        v = self.v
        if v.mode != "GUIDED" and v.mode is not None and self.mt - self.phase_mt > 2.5:
            self._sent.pop("mode", None)
            self._go("GUIDED", now)
            return
        if v.armed or v.command_status(400) == "accepted":
            self.t_armed, self.armed_mt = now, self.mt
            self._go("TAKEOFF", now)
            self._climb_by_goto = v.rel_alt > 1.0  # already in the air: NAV_TAKEOFF would be refused
            if not self._climb_by_goto:
                v.takeoff(self.cfg.flight.altitude_m, now)
            self._sent["takeoff"] = now
            return
        if self.mt - self.phase_mt > self.cfg.flight.arm_timeout_s:
            self._abort(now, "arming refused: " + (v.statustext[-1] if v.statustext else "no reason given"))
            return
        st = v.command_status(400)
        if st in (None, "denied", "temporarily_rejected", "failed", "timeout", "unsupported") and self._due("arm", now):
            v.arm(now)

    def _takeoff(self, now):
        v, f = self.v, self.cfg.flight
        if not v.armed and v.command_status(22) != "pending" and self.mt - self.phase_mt > 3.0:
            if self._airborne:
                return  # disarmed after leaving the ground: _safety ends the mission
            if self._rearms >= MAX_REARM:
                self._abort(now, f"disarmed before take-off ({self._rearms + 1} times)")
                return
            self._rearms += 1
            self._event(f"disarmed before take-off: arming again ({self._rearms}/{MAX_REARM})", "warning")
            for cmd in (400, 22):  # the old ACKs do not count for the new attempt
                v.commands.pop(cmd, None)
            self._sent.pop("arm", None)
            self._go("ARM", now)
            return
        if v.rel_alt >= f.altitude_m - max(1.0, 0.05 * f.altitude_m):
            self._climb_by_goto = False
            v.change_speed(f.speed_m_s, now)
            self._go("CENTRE", now)
            self._goto(0.0, 0.0, now)
            return
        if self.mt - self.phase_mt > f.takeoff_timeout_s:
            self._event("take-off timed out", "error")
            self._finish(now, "take-off timeout")
            return
        if self._climb_by_goto and v.enu is not None:  # resumed in the air: NAV_TAKEOFF needs the ground
            if self._due("climb", now):
                v.goto(v.enu[0], v.enu[1], f.altitude_m)
            return
        failed = v.command_status(22) in ("denied", "temporarily_rejected", "failed", "timeout")
        if failed and self._due("takeoff", now):
            v.takeoff(f.altitude_m, now)

    def _centre(self, now):
        if self._reached(0.0, 0.0):
            poly = self.cfg.area.polygon_enu
            e, n = self.v.enu[:2]
            i0 = int(np.argmin([math.hypot(p[0] - e, p[1] - n) for p in poly]))
            self._waypoints = [poly[(i0 + k) % len(poly)] for k in range(len(poly) + 1)]
            self._n_waypoints = len(self._waypoints)
            self._event(f"perimeter scan: {len(poly)} vertices")
            self._go("PERIMETER", now)
            self._goto(*self._waypoints[0], now)
        else:
            self._goto(0.0, 0.0, now)

    def _perimeter(self, now):
        while self._waypoints and self._reached(*self._waypoints[0]):
            self._waypoints.pop(0)
        if self._waypoints:
            self._goto(*self._waypoints[0], now)
        else:
            self._go("INITIAL", now)
            self._initial(now)

    def _initial(self, now):
        self.loc.mark_initial(now)  # Algorithm 2's initial stage: the measurements up to here (onboard.alg2)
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
            if self._hex_t0 is not None:
                self.loc.mark_refine(self.refining, self._hex_t0, now, self.cfg.refine.radius_m)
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
            w = self.loc.refine_windows.get(v)
            if w is not None:
                self.loc.mark_refine(u, w[0], w[1], w[2])
            self._refined.append(u)
            self.refine_log.append((u, now, now))
            self._next_ue(now)
            return
        self.refining = u
        self._refine_t0, self._refine_mt0 = now, self.mt
        self._hex_t0 = None  # when the hexagon's first vertex is reached: Algorithm 2's refined stage starts there
        self._hex_centre = self.loc.estimate(u, now, fit=steer_fit).position
        self._theta0 = math.atan2(n - self._hex_centre[1], e - self._hex_centre[0])
        self._k = 0
        self._last_update = self.mt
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
        r = self.cfg.refine
        u = self.refining
        wp = hexagon(self._hex_centre, r.radius_m, self._theta0, self._k)
        reached = self._reached(*wp)
        if reached or self.mt - self._last_update >= r.update_period_s:
            est = self.loc.estimate(u, now, fit=self.cfg.localise.steer == "path_loss")
            if est.position is not None:
                self._hex_centre = est.position  # the pattern follows the estimate
            self._last_update = self.mt
        if reached:
            if self._k == 0:
                self._hex_t0 = now
                self.loc.mark_refine(u, now, None, r.radius_m)
                self._lap_centre = tuple(self._hex_centre)
            self._k += 1
            if self._k > 1 and (self._k - 1) % 6 == 0 and self._lap_done(u, (self._k - 1) // 6):
                self._next_ue(now)
                return
        if self.mt - self._refine_mt0 > r.timeout_s:
            self._event(f"refinement of {u} timed out", "warning")
            self._next_ue(now)
            return
        self._goto(*hexagon(self._hex_centre, r.radius_m, self._theta0, self._k), now)

    def _lap_done(self, u: str, lap: int) -> bool:
        """Lap ``lap`` (1, 2, …) of u's hexagon is closed: whether u's refinement ends here (``refine.until``)."""
        r = self.cfg.refine
        if r.until != "converged":
            return lap >= r.laps
        tol = r.converge_m if r.converge_m is not None else self.cfg.flight.acceptance_radius_m
        moved = math.hypot(self._hex_centre[0] - self._lap_centre[0], self._hex_centre[1] - self._lap_centre[1])
        self._lap_centre = tuple(self._hex_centre)
        converged = moved < tol
        self._event(f"{u}: lap {lap}: the estimate moved {moved:.1f} m"
                    + (" (converged)" if converged else f" (≥ {tol:g} m: another lap)" if lap < r.laps
                       else f" (≥ {tol:g} m; {r.laps} laps flown: the most)"))
        return converged or lap >= r.laps

    def _report(self, now, rtl: bool = True):
        self.estimates = self.loc.estimates(now, final=True)
        self.missing = [u for u, e in self.estimates.items() if not e.found]
        self.final = True
        if self.refining is not None:
            self.refine_log.append((self.refining, self._refine_t0, now))
            if self._hex_t0 is not None:
                self.loc.mark_refine(self.refining, self._hex_t0, now, self.cfg.refine.radius_m)
            self.refining = None
        self._go("REPORT", now)
        self._go("RTL", now)
        if rtl:
            self._set_mode("RTL", now)
        self._sent["rtl"] = now  # sent, or the autopilot is already coming home

    def _rtl(self, now):
        v = self.v
        if not v.armed and (v.mode in ("RTL", "LAND") or v.rel_alt < 1.0 or now - self.phase_t > 5.0):
            self._landed(now)
            return
        if v.mode not in ("RTL", "LAND") and v.armed and self._due("rtl", now):
            self._set_mode("RTL", now)  # not acknowledged yet (a mode someone else set pauses the mission)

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
