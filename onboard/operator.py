"""Operator authority: who commands the vehicle, as ArduPilot's companion-computer convention expects.

The pilot and the operator outrank the mission (design.md, "Rehearsal"). :class:`Authority` is the mission's
record of it:

* **Which modes onboard commanded.** :meth:`Authority.commanded` is called with every mode the mission sends
  (DO_SET_MODE); a mode change seen in the autopilot's HEARTBEAT (``Vehicle.mode_changes``) is the mission's own
  only when it is a mode commanded since the last change seen — anything else was set by someone else: a ground
  station, the RC transmitter, or an autopilot failsafe (ArduCopter's GCS/battery/EKF/fence failsafes switch to
  RTL or LAND themselves). Which of them cannot always be told; :meth:`Authority.who` says ``gcs SYS/COMP`` when
  a ground station's mode/reposition/RTL/LAND/arm command was seen within :data:`WHO_WINDOW_S` (the router
  forwarded it to us), ``autopilot`` when the autopilot's newest STATUSTEXT names a failsafe, else ``unknown``
  (RC, or a ground station whose commands the router does not show us).
* **Pause.** While paused the mission sends nothing to the vehicle (no mode, no position target, no arming):
  whatever the operator does — LOITER, "fly here" (MAV_CMD_DO_REPOSITION, which ArduCopter flies in GUIDED),
  GUIDED — stays the operator's. Only an explicit operator action resumes: MAV_CMD_DO_PAUSE_CONTINUE
  (:data:`PAUSE_CONTINUE`, param1 = 1) in a COMMAND_LONG/COMMAND_INT addressed to our component (compid 191);
  a GUIDED switch does not.
* **The mission clock.** :meth:`Authority.tick` accumulates vehicle time only while not paused: every mission
  timer (phase timeouts, the refinement timeout and update period, the mission time limit) counts on it, so a
  pause freezes them.
* **The log.** :meth:`Authority.record` keeps every operator action ``{t, action, mode, by, detail}`` (also given
  to ``on_action``: flight.mcap ``/operator``).
"""

from __future__ import annotations

from collections.abc import Callable

PREFLIGHT = ("INIT", "WAIT_GNSS", "GUIDED", "ARM")
FLIGHT = ("TAKEOFF", "CENTRE", "PERIMETER", "INITIAL", "REFINE")

__all__ = ["MAX_REARM", "PAUSE_CONTINUE", "SEVERITY", "WHO_WINDOW_S", "Authority", "OperatorAuthority", "last_text"]

PAUSE_CONTINUE = 193  # MAV_CMD_DO_PAUSE_CONTINUE: param1 0 = pause, 1 = continue
MAX_REARM = 2  # re-arm attempts after the autopilot disarmed on the ground before take-off (never after an
# operator's or a failsafe's disarm, never once airborne)
WHO_WINDOW_S = 3.0  # a ground station's command this recent (vehicle time) explains a mode change
SEVERITY = {"emergency": 0, "alert": 1, "critical": 2, "error": 3, "warning": 4, "notice": 5, "info": 6, "debug": 7}
_FAILSAFE_WORDS = ("failsafe", "fence", "ekf", "battery", "crash", "radio")


class Authority:
    """The mission's record of who commands the vehicle (see the module docstring).

    Attributes
    ----------
    paused : the mission sends nothing to the vehicle
    pause_reason : why (``LOITER by gcs 255/190``, ``paused by gcs 255/190``, …)
    active_s : unpaused vehicle time since the mission's first turn, s (the mission clock)
    actions : every operator action, ``{t, action, mode, by, detail}``
    """

    def __init__(self, on_action: Callable[[dict], None] | None = None):
        self.expect: list[str] = []  # modes commanded since the last mode change seen, oldest first
        self.paused = False
        self.pause_reason = ""
        self.active_s = 0.0
        self._t_last: float | None = None
        self.actions: list[dict] = []
        self.on_action = on_action

    def tick(self, now: float) -> float:
        """Advance the mission clock to vehicle time ``now`` (counting only while not paused); returns it."""
        if self._t_last is not None and now > self._t_last:
            if not self.paused:
                self.active_s += now - self._t_last
            self._t_last = now
        elif self._t_last is None:
            self._t_last = now
        return self.active_s

    def commanded(self, mode: str) -> None:
        """Onboard has just commanded ``mode``."""
        if not self.expect or self.expect[-1] != mode:
            self.expect.append(mode)

    def ours(self, new_mode: str) -> bool:
        """Whether a mode change to ``new_mode`` seen in HEARTBEAT is one onboard commanded (since the last change
        seen; two commands may land between two HEARTBEATs)."""
        if new_mode in self.expect:
            del self.expect[: self.expect.index(new_mode)]  # it and what was commanded after it may still come
            return True
        self.expect = []  # someone else has the vehicle: a later switch back is not ours either
        return False

    @staticmethod
    def who(vehicle, t: float | None, commands: tuple[int, ...] | None = None) -> str:
        """Who most likely caused what the vehicle just did at vehicle time ``t`` (see the module docstring).

        ``commands``: only a ground station's message of these command ids counts (None: any operator command).
        """
        for ts, sysid, compid, kind, value in reversed(vehicle.gcs_seen):
            if t is not None and ts is not None and t - ts > WHO_WINDOW_S:
                break
            command = 176 if kind == "SET_MODE" else value  # SET_MODE carries the mode, not a command id
            if commands is None or command in commands:
                return f"gcs {sysid}/{compid}"
        text = last_text(vehicle, t)
        if text and any(w in text.lower() for w in _FAILSAFE_WORDS):
            return "autopilot"
        return "unknown"

    def record(self, t: float | None, action: str, mode: str | None, by: str, detail: str = "") -> dict:
        a = {"t": t, "action": action, "mode": mode, "by": by, "detail": detail}
        self.actions.append(a)
        if self.on_action is not None:
            self.on_action(a)
        return a


def last_text(vehicle, t: float | None = None, within_s: float = WHO_WINDOW_S) -> str:
    """The autopilot's newest STATUSTEXT if it came within ``within_s`` of vehicle time ``t`` (else "")."""
    if not vehicle.statustext:
        return ""
    ts = vehicle.statustext_t
    if t is not None and ts is not None and t - ts > within_s:
        return ""
    return vehicle.statustext[-1]


class OperatorAuthority:
    """The mission's side of operator authority, mixed into :class:`onboard.mission.Mission` (which provides
    ``v``, ``auth``, ``phase``, ``cfg`` and the phase machinery: ``_go``, ``_finish``, ``_next_ue``, ``_landed``,
    ``_set_mode``, ``_event``, ``_text``, ``_mark``). Called once per turn before the phase handler."""

    def _operator(self, now: float) -> None:
        """Apply what others did since the last turn: mode and arming changes, commands addressed to us."""
        v = self.v
        changes, v.mode_changes = v.mode_changes, []
        for t, _old, new in changes:
            self._mode_changed(now if t is None else t, new)
        arms, v.arm_changes = v.arm_changes, []
        for t, armed in arms:
            self._arm_changed(now if t is None else t, armed)
        cmds, v.gcs_commands = v.gcs_commands, []
        for c in cmds:
            self._gcs_command(now, c)

    def _mode_changed(self, t: float, new: str) -> None:
        a = self.auth
        if a.ours(new):
            return
        by = a.who(self.v, t)
        detail = last_text(self.v, t)
        a.record(t, "mode", new, by, detail)
        if self.done:
            return
        self._event(f"mode {new} set by {by}" + (f" ({detail})" if detail else ""), "warning")
        if new == "GUIDED" and self.phase in PREFLIGHT and not self.paused:
            return  # the mode the mission wants anyway
        if new in ("RTL", "LAND") and self.phase in FLIGHT:
            self._resume_phase, self._cut = self.phase, self.refining
            self._pause(t, f"{new} by {by}", "warning")
            self._mark(t, "search_ended", f"operator {new}" + (f": {detail}" if detail else ""))
            self._text("warning", f"search ended: operator {new}")
            self._finish(t, f"operator {new}", rtl=False)
            return
        self._pause(t, f"{new} by {by}", "warning")

    def _arm_changed(self, t: float, armed: bool) -> None:
        v, a = self.v, self.auth
        if armed:
            if not (self.phase in ("ARM", "TAKEOFF") and "arm" in self._sent):
                a.record(t, "arm", v.mode, a.who(v, t, (400,)))
            return
        if self.phase in ("REPORT", "RTL") or self.done:
            return  # the landing at the end
        by = a.who(v, t, (400, 176, 20, 21))
        a.record(t, "disarm", v.mode, by, last_text(v, t))
        if self.phase in ("ARM", "TAKEOFF") and not self._airborne and by != "unknown" and not self.paused:
            self._pause(t, f"disarmed by {by}", "warning")  # never re-armed: only a resume does that

    def _gcs_command(self, now: float, c) -> None:
        v, a = self.v, self.auth
        if int(c.command) != PAUSE_CONTINUE:
            v.ack(c, 3)  # MAV_RESULT_UNSUPPORTED
            return
        who = f"gcs {c.get_srcSystem()}/{c.get_srcComponent()}"
        p1 = float(c.param1)
        why = ""
        if self.done:
            why = f"mission over ({self.phase})"
        elif p1 == 0:
            self._pause(now, f"paused by {who}", "notice", hold=True)
        elif p1 == 1:
            why = self._resume(now, who)
        else:
            why = f"param1 {p1:g}: 0 pauses, 1 continues"
        action = "pause" if p1 == 0 else "resume" if p1 == 1 else "pause_continue"
        a.record(now, action if not why else action + "_denied", v.mode, who, why)
        v.ack(c, 2 if why else 0)  # MAV_RESULT_DENIED / ACCEPTED
        if why:
            self._event(f"{action} denied: {why}", "warning")
            self._text("warning", f"{action} denied: {why}")

    def _pause(self, t: float, reason: str, severity: str, hold: bool = False) -> None:
        a = self.auth
        if a.paused:
            return
        a.paused, a.pause_reason = True, reason
        self._mark(t, "pause", reason)
        self._event(f"mission paused: {reason}", "warning")
        self._text(severity, reason if reason.startswith("paused") else f"paused: {reason}")
        v = self.v
        if hold and self.phase in FLIGHT + ("REPORT", "RTL") and v.armed and v.enu is not None:
            self.v.goto(v.enu[0], v.enu[1], max(v.enu[2], 1.0))  # GUIDED hold where it is, as ArduCopter pauses

    def _resume(self, now: float, who: str) -> str:
        """Resume on the operator's command; returns why not ("" when resumed)."""
        a, v, s = self.auth, self.v, self.cfg.safety
        if not a.paused:
            return ""  # running already: nothing to do (accepted)
        if self._resume_phase is not None:
            if not v.armed or v.rel_alt < 1.0:
                return "landed: search over"
            if v.battery_pct is not None and v.battery_pct <= s.battery_rtl_percent:
                return f"battery {v.battery_pct:.0f}% <= {s.battery_rtl_percent:.0f}%"
        a.paused, a.pause_reason = False, ""
        self._mark(now, "resume", f"by {who}")
        self._event(f"mission resumed by {who}", "info")
        self._text("notice", f"resumed by {who}")
        self._target_sent = None
        if self._resume_phase is not None:  # the search goes on where the operator's RTL/LAND cut it
            phase, self._resume_phase = self._resume_phase, None
            self.reason, self.final, self.t_done = "", False, None
            self._set_mode("GUIDED", now)
            self._sent["mode"] = now
            self._climb_by_goto = phase == "TAKEOFF"
            if phase == "REFINE":
                if self._cut is not None:
                    self._queue.insert(0, self._cut)
                self._cut = None
                self._next_ue(now)
            else:
                self._go(phase, now)
        elif self.phase in PREFLIGHT or (self.phase == "TAKEOFF" and not v.armed and not self._airborne):
            if self.phase in ("ARM", "TAKEOFF"):
                v.commands.pop(176, None)
                self._sent.pop("mode", None)
                self._go("GUIDED", now)  # the mission sets GUIDED itself, then arms
        elif self.phase in FLIGHT:
            self._set_mode("GUIDED", now)
            self._sent["mode"] = now
            self._climb_by_goto = self.phase == "TAKEOFF"
        elif self.phase in ("REPORT", "RTL") and v.armed:
            self._set_mode("RTL", now)  # our own return home goes on
            self._sent["rtl"] = now
        return ""

    def _while_paused(self, now: float) -> None:
        """Paused: send nothing; notice only the vehicle landing (then the mission is over)."""
        v = self.v
        if v.armed or not (self._airborne or self.phase in ("REPORT", "RTL")):
            return
        if not self.final:
            self._finish(now, f"landed by operator ({self.auth.pause_reason})", rtl=False)
        self._landed(now)
