"""AUTO missions of the built-in autopilot: mission items and the AUTO state machine (ArduCopter's mode_auto).

The items are MISSION_ITEM_INT as received; NAV_WAYPOINT (with hold time), NAV_LOITER_UNLIM, NAV_LOITER_TIME,
NAV_RTL, NAV_LAND, NAV_TAKEOFF and DO_CHANGE_SPEED act; DO_JUMP and anything else are skipped (the latter
with a STATUSTEXT).  :class:`AutoMission` is a mixin of :class:`sitl.autopilot.Autopilot`: it uses the
autopilot's position estimate, targets, parameters and ``text``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

SEV_WARNING, SEV_INFO = 4, 6


@dataclass
class MissionItem:
    """One mission item as received (MISSION_ITEM_INT fields); x/y in degE7 for global frames."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = 0


NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_RTL, NAV_LAND, NAV_TAKEOFF = 16, 17, 19, 20, 21, 22
DO_CHANGE_SPEED, DO_JUMP = 178, 177
FRAMES_ABSOLUTE = {0, 5}  # MAV_FRAME_GLOBAL(_INT): altitude AMSL; 3, 6, 10, 11: relative to home


class AutoMission:
    """AUTO-mode mission state of the autopilot (mixin)."""

    def item_target(self, it: MissionItem) -> list[float]:
        """NED target of a mission item; lat/lon 0 means 'here', alt 0 on a waypoint means 'current'."""
        if it.x == 0 and it.y == 0:
            n, e = self.pos[0], self.pos[1]
        else:
            n, e, _ = self.ned_of(it.x / 1e7, it.y / 1e7, 0.0)
        alt = it.z - self.home[2] if it.frame in FRAMES_ABSOLUTE else it.z
        return [n, e, -alt]

    def mission_nav_items(self):
        return [it for it in self.mission[1:] if it.command in (NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME,
                                                                 NAV_RTL, NAV_LAND, NAV_TAKEOFF)]

    def set_mission_current(self, seq: int) -> bool:
        if not 0 <= seq < max(1, len(self.mission)):
            return False
        self.mission_seq = max(1, seq)
        if self.mode == "AUTO":
            self._start_item()
        return True

    def _start_item(self):
        """Begin mission item ``mission_seq`` (skipping DO items after applying them)."""
        while self.mission_seq < len(self.mission):
            it = self.mission[self.mission_seq]
            if it.command == DO_CHANGE_SPEED:
                if it.param2 > 0:
                    self.speed_xy = float(it.param2)
                self.mission_seq += 1
                continue
            if it.command == DO_JUMP:
                self.mission_seq += 1
                continue
            if it.command not in (NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_RTL, NAV_LAND, NAV_TAKEOFF):
                self.text(SEV_WARNING, f"Mission: {it.seq} unsupported command {it.command} skipped")
                self.mission_seq += 1
                continue
            break
        self.mission_hold_until = None
        self.events.append(("mission_current", self.mission_seq))
        if self.mission_seq >= len(self.mission):
            self.phase = "done"
            self.tgt_pos = list(self.pos)
            return
        it = self.mission[self.mission_seq]
        self.phase = "item"
        if it.command == NAV_TAKEOFF:
            alt = it.z - self.home[2] if it.frame in FRAMES_ABSOLUTE else it.z
            self.tgt_pos = [self.pos[0], self.pos[1], -max(alt, 1.0)]
            if self.landed and self.armed:
                self.landed = False
                self.takeoff_alt = max(alt, 1.0)
                self._reset_integrators()
        elif it.command in (NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME):
            tgt = self.item_target(it)
            if it.z == 0 and it.frame not in FRAMES_ABSOLUTE:
                tgt[2] = self.pos[2]
            self.tgt_pos = tgt
        elif it.command == NAV_LAND:
            tgt = self.item_target(it)
            self.tgt_pos = [tgt[0], tgt[1], self.pos[2]]
            self.phase = "land_fly"
        elif it.command == NAV_RTL:
            self.phase = "rtl"
            self.rtl_phase = "climb"
            self.rtl_alt = self._rtl_return_alt()

    def _reached(self, tgt, radius: float) -> bool:
        return (math.hypot(tgt[0] - self.pos[0], tgt[1] - self.pos[1]) <= radius
                and abs(tgt[2] - self.pos[2]) <= max(0.5, radius / 2))

    def _mission_update(self):
        if self.phase == "done" or self.mission_seq >= len(self.mission):
            return
        it = self.mission[self.mission_seq]
        radius = self.params["WPNAV_RADIUS"] / 100.0
        if self.phase == "rtl":
            if self._rtl_update():
                self._item_done()
            return
        if self.phase in ("land_fly", "land"):
            if self.phase == "land_fly" and self._reached([self.tgt_pos[0], self.tgt_pos[1], self.pos[2]], radius):
                self.phase = "land"
            if self.phase == "land":
                self._land_descent()
            return
        if it.command == NAV_TAKEOFF:
            if self.rel_alt() >= -self.tgt_pos[2] - 0.5:
                self._item_done()
            return
        if it.command == NAV_LOITER_UNLIM:
            return
        if self.mission_hold_until is None:
            if self._reached(self.tgt_pos, radius if it.command == NAV_WAYPOINT and it.param1 <= 0 else 0.5):
                hold = it.param1 if it.command == NAV_WAYPOINT else it.param1
                self.mission_hold_until = self.t + max(0.0, hold)
                self._send_reached(it.seq)
        elif self.t >= self.mission_hold_until:
            self._item_done(sent=True)

    def _send_reached(self, seq):
        if self.mission_reached_sent != seq:
            self.mission_reached_sent = seq
            self.events.append(("mission_reached", seq))
            self.history.append((round(self.t, 4), "mission_reached", seq))
            self.text(SEV_INFO, f"Reached command #{seq}")

    def _item_done(self, sent: bool = False):
        it = self.mission[self.mission_seq]
        if not sent:
            self._send_reached(it.seq)
        self.mission_seq += 1
        self._start_item()
