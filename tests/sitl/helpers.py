"""Lockstep pymavlink client for the SITL tests: the vehicle advances only when the client says so."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

HOME = (45.4642, 9.1900, 120.0)  # near Milan, like the paper's HeliFly field (Sec. VI-A)


class LockstepClient:
    """A pymavlink connection to ``vehicle`` that steps the vehicle ``dt`` at a time and collects messages."""

    def __init__(self, vehicle, url: str | None = None, source_system: int = 255, heartbeat: bool = True):
        if url is None:
            url = f"tcp:127.0.0.1:{vehicle.addresses['tcp'][1]}"
        self.v = vehicle
        self.conn = mavutil.mavlink_connection(url, source_system=source_system, source_component=190,
                                               dialect="ardupilotmega", autoreconnect=False)
        self.mav = self.conn.mav
        self.heartbeat = heartbeat
        self.t = vehicle.time
        self.log = []
        self.inbox = []  # received but not yet examined by wait()
        self._last_hb = -1.0

    def step(self, dt: float = 0.1):
        if self.heartbeat and self.t - self._last_hb >= 1.0:
            self.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            self._last_hb = self.t
        self.t += dt
        self.v.advance_to(self.t)
        out = []
        while True:
            m = self.conn.recv_match(blocking=False)
            if m is None:
                break
            if m.get_type() != "BAD_DATA":
                out.append(m)
        self.log.extend(out)
        self.inbox.extend(out)
        return out

    def run(self, seconds: float, dt: float = 0.1):
        self.inbox.clear()
        out = []
        end = self.t + seconds
        while self.t < end - 1e-9:
            out += self.step(dt)
        self.inbox.clear()
        return out

    def wait(self, pred, timeout: float, dt: float = 0.1):
        """Step until ``pred(msg)`` is true for a received message (returned) or ``timeout`` sim-s pass."""
        end = self.t + timeout
        while True:
            while self.inbox:
                m = self.inbox.pop(0)
                if pred(m):
                    return m
            if self.t >= end:
                return None
            self.step(dt)

    def wait_type(self, mtype: str, timeout: float = 5.0, cond=None):
        return self.wait(lambda m: m.get_type() == mtype and (cond is None or cond(m)), timeout)

    def command(self, cmd: int, *params, timeout: float = 3.0):
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(1, 1, cmd, 0, *p)
        return self.wait_type("COMMAND_ACK", timeout, lambda m: m.command == cmd)

    def close(self):
        self.conn.close()
