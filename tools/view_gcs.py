"""The live page's ground station: a pymavlink link to one of the vehicle's ground-station ports.

It is what an operator's QGroundControl or MAVProxy is (docs/rehearsal.md), with one difference: it is system
250, not MAV_GCS_SYSID (255), so its 1 Hz HEARTBEAT never feeds the vehicle's GCS failsafe — a page open beside
the run (on by default in real time) must not keep the failsafe of the team's own ground station quiet when that
one goes silent (ArduCopter takes commands from any system id while SYSID_ENFORCE is 0, its default). The streams
it needs are asked for with MAV_CMD_SET_MESSAGE_INTERVAL (SYS_STATUS, GPS_RAW_INT, POSITION_TARGET_GLOBAL_INT at
2 Hz); the operator's commands are RTL and LAND by SET_MODE, pause and resume by COMMAND_LONG
MAV_CMD_DO_PAUSE_CONTINUE (param1 0 / 1) to the onboard computer (system 1, component 191). It reads on a thread
of its own and never touches the simulation.
"""

from __future__ import annotations

import threading
import time
from typing import Any

ONBOARD_COMPID = 191
GCS_SYSID = 250  # not MAV_GCS_SYSID (255): the page never feeds the GCS failsafe (module docstring)
STREAMS_HZ = {"SYS_STATUS": 2.0, "GPS_RAW_INT": 2.0, "POSITION_TARGET_GLOBAL_INT": 2.0}
HEARTBEAT_TIMEOUT_S = 3.0  # no HEARTBEAT for this long (wall): the link is shown lost
ACTIONS = ("rtl", "land", "pause", "resume")


class GcsClient:
    """A ground-station MAVLink link on a thread (``tcp:HOST:PORT`` or any pymavlink URL).

    ``state()`` returns the newest mode, armed flag, battery (SYS_STATUS), GNSS (GPS_RAW_INT), guided target
    (lat/lon) and the link's age; ``on_text(severity, text, compid)`` is called for each STATUSTEXT, ``on_ack`` for
    each COMMAND_ACK; ``command(action)`` sends one of :data:`ACTIONS`.
    """

    def __init__(self, url: str, on_text=None, on_ack=None):
        self.url = url
        self.on_text = on_text
        self.on_ack = on_ack
        self._lock = threading.Lock()
        self._state: dict[str, Any] = {"connected": False, "mode": None, "armed": None}
        self._stop = threading.Event()
        self._conn = None
        self._send_lock = threading.Lock()  # pymavlink's sender (sequence numbers) is not thread-safe
        self._last_hb = 0.0
        self._thread = threading.Thread(target=self._run, name="view-gcs", daemon=True)

    def start(self) -> GcsClient:
        self._thread.start()
        return self

    def state(self) -> dict[str, Any]:
        with self._lock:
            s = dict(self._state)
        s["connected"] = bool(self._last_hb) and time.monotonic() - self._last_hb < HEARTBEAT_TIMEOUT_S
        return s

    def _connect(self):
        from pymavlink import mavutil

        conn = mavutil.mavlink_connection(self.url, source_system=GCS_SYSID, source_component=190,
                                          dialect="ardupilotmega", autoreconnect=True)
        return conn

    def _ask_streams(self, conn) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as m

        for name, hz in STREAMS_HZ.items():
            mid = getattr(m, f"MAVLINK_MSG_ID_{name}")
            conn.mav.command_long_send(1, 1, m.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, 1e6 / hz, 0, 0, 0, 0, 0)

    def _run(self) -> None:
        from pymavlink import mavutil

        while not self._stop.is_set():
            try:
                conn = self._conn = self._connect()
            except OSError:
                self._stop.wait(1.0)
                continue
            next_hb, asked = 0.0, False
            try:
                while not self._stop.is_set():
                    now = time.monotonic()
                    if now >= next_hb:
                        with self._send_lock:
                            conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS,
                                                    mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                        next_hb = now + 1.0
                    msg = conn.recv_match(blocking=True, timeout=0.2)
                    if msg is None:
                        continue
                    if not asked and msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
                        with self._send_lock:
                            self._ask_streams(conn)
                        asked = True
                    self._handle(msg)
            except (OSError, ConnectionError):
                self._stop.wait(1.0)
            finally:
                try:
                    conn.close()
                except OSError:
                    pass

    def _handle(self, msg) -> None:
        from pymavlink import mavutil

        t = msg.get_type()
        if t == "HEARTBEAT":
            if msg.get_srcSystem() != 1 or msg.get_srcComponent() != 1:
                return
            mode = mavutil.mode_mapping_acm.get(int(msg.custom_mode), str(msg.custom_mode))
            armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            self._last_hb = time.monotonic()
            with self._lock:
                self._state.update(mode=mode, armed=armed)
        elif t == "SYS_STATUS":
            with self._lock:
                self._state["battery"] = {"voltage_v": msg.voltage_battery / 1000.0,
                                          "remaining_pct": None if msg.battery_remaining < 0 else
                                          int(msg.battery_remaining)}
        elif t == "GPS_RAW_INT":
            fix = {0: "no GPS", 1: "no fix", 2: "2D", 3: "3D", 4: "DGPS", 5: "RTK float", 6: "RTK fixed"}
            with self._lock:
                self._state["gnss"] = {"fix_type": int(msg.fix_type), "fix": fix.get(int(msg.fix_type), "?"),
                                       "satellites": int(msg.satellites_visible)}
        elif t == "POSITION_TARGET_GLOBAL_INT":
            with self._lock:
                self._state["target"] = {"lat": msg.lat_int * 1e-7, "lon": msg.lon_int * 1e-7}
        elif t == "STATUSTEXT" and self.on_text is not None:
            self.on_text(int(msg.severity), str(msg.text).rstrip("\x00"), msg.get_srcComponent())
        elif t == "COMMAND_ACK" and self.on_ack is not None:
            self.on_ack(int(msg.command), int(msg.result))

    def command(self, action: str) -> None:
        """Send an operator command: ``rtl``, ``land`` (SET_MODE), ``pause``, ``resume`` (DO_PAUSE_CONTINUE to
        the onboard computer). Raises ValueError for another action, ConnectionError without a link."""
        from pymavlink import mavutil

        if action not in ACTIONS:
            raise ValueError(f"unknown action {action!r}; one of {', '.join(ACTIONS)}")
        conn = self._conn
        if conn is None or not self.state()["connected"]:
            raise ConnectionError("no MAVLink link to the vehicle")
        m = mavutil.mavlink
        with self._send_lock:
            if action in ("rtl", "land"):
                conn.mav.set_mode_send(1, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, {"rtl": 6, "land": 9}[action])
            else:
                conn.mav.command_long_send(1, ONBOARD_COMPID, m.MAV_CMD_DO_PAUSE_CONTINUE, 0,
                                           1 if action == "resume" else 0, 0, 0, 0, 0, 0, 0)

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=3)
