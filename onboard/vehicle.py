"""The MAVLink port: a non-blocking ArduCopter client (pymavlink) and the UAV's telemetry history.

Works unchanged against the harness SITL and a real ArduPilot: it asks for the streams it needs
(MAV_CMD_SET_MESSAGE_INTERVAL, and REQUEST_DATA_STREAM for older firmware), commands with COMMAND_LONG and
matches COMMAND_ACKs, flies GUIDED with SET_POSITION_TARGET_GLOBAL_INT. Nothing here ever blocks or sleeps:
:meth:`Vehicle.poll` drains what has arrived, :meth:`Vehicle.service` re-sends unacknowledged commands after
``command_timeout_s`` **of vehicle time** (design.md, Time). The telemetry history lets a measurement be tagged
with the UAV position at its own time (:meth:`Vehicle.position_at`).
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

from onboard.history import TimeHistory  # noqa: E402
from onboard.signing import enable_signing, load_signing_key  # noqa: E402

__all__ = ["COPTER_MODES", "CommandState", "Vehicle"]

# ArduCopter custom_mode numbers
COPTER_MODES = {
    "STABILIZE": 0, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9, "BRAKE": 17,
}  # fmt: skip
MODE_NAMES = {v: k for k, v in COPTER_MODES.items()}
POSITION_ONLY_MASK = 0b0000_1101_1111_1000  # ignore velocity, acceleration, yaw, yaw rate
_TIMED = {"GLOBAL_POSITION_INT", "SYSTEM_TIME", "ATTITUDE", "LOCAL_POSITION_NED", "SCALED_IMU", "RAW_IMU",
          "SCALED_PRESSURE", "NAV_CONTROLLER_OUTPUT", "SERVO_OUTPUT_RAW"}  # fmt: skip


@dataclass
class CommandState:
    """A COMMAND_LONG in flight: ``status`` is pending, accepted, in_progress, denied, failed, … or timeout."""

    command: int
    params: tuple
    sent_t: float | None
    attempts: int = 1
    status: str = "pending"
    result: int | None = None


# commands by which an operator takes the vehicle from the mission (seen when the router forwards them to us)
_OPERATOR_COMMANDS = {mav.MAV_CMD_DO_SET_MODE, mav.MAV_CMD_DO_REPOSITION, mav.MAV_CMD_NAV_RETURN_TO_LAUNCH,
                      mav.MAV_CMD_NAV_LAND, mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_DO_PAUSE_CONTINUE}
_RESULTS = {0: "accepted", 1: "temporarily_rejected", 2: "denied", 3: "unsupported", 4: "failed", 5: "in_progress",
            6: "cancelled"}  # fmt: skip


class Vehicle:
    """ArduCopter over pymavlink, non-blocking.

    Parameters
    ----------
    url : pymavlink connection string (``tcp:127.0.0.1:5760``, ``udpin:0.0.0.0:14550``, ``/dev/ttyTHS1,921600``)
        or an open pymavlink connection.
    mission : onboard.mission_config.MissionConfig — area (for east/north), flight, mavlink settings
    on_receive, on_send : callbacks given each pymavlink message received from the vehicle / sent to it
    """

    def __init__(
        self,
        url,
        mission,
        on_receive: Callable | None = None,
        on_send: Callable | None = None,
        history: int = 4096,
    ):
        self.mission = mission
        mc = mission.mavlink
        if isinstance(url, str):
            kw = {"baud": int(url.split(",")[1])} if "," in url else {}
            dev = url.split(",")[0]
            self.conn = mavutil.mavlink_connection(
                dev, source_system=mc.source_system, source_component=mc.source_component,
                dialect="ardupilotmega", autoreconnect=True, **kw,
            )  # fmt: skip
        else:
            self.conn = url
        if mc.signing_key:  # MAVLink 2 signing with the vehicle's key (onboard.signing)
            enable_signing(self.conn, load_signing_key(mc.signing_key))
        self.on_receive = on_receive
        self.on_send = on_send
        self.target_system: int | None = None
        self.target_component = 1
        # state
        self.time_s: float | None = None  # latest vehicle time seen (time_boot_ms), s
        self.heartbeat_seen = False
        self.custom_mode: int | None = None
        self.armed = False
        self.system_status = 0
        self.fix_type = 0
        self.satellites = 0
        self.lat: float | None = None
        self.lon: float | None = None
        self.alt_amsl: float | None = None
        self.rel_alt = 0.0
        self.enu: tuple[float, float, float] | None = None
        self.vel_ned = (0.0, 0.0, 0.0)
        self.battery_pct: float | None = None
        self.voltage_v: float | None = None
        self.home: tuple[float, float, float] | None = None
        self.landed_state = 0
        self.statustext: deque[str] = deque(maxlen=20)
        self.statustext_t: float | None = None  # vehicle time of the newest STATUSTEXT
        self.n_received = 0
        self.n_received_turn = 0
        self.last_position_t: float | None = None
        self._pos = TimeHistory(history, 7)  # rows (t, e, n, u, ve, vn, vu)
        self._att = TimeHistory(history, 4)  # rows (t, roll, pitch, unwrapped yaw)
        self.attitude: tuple[float, float, float] | None = None  # latest (roll, pitch, yaw) rad
        self.commands: dict[int, CommandState] = {}
        self._streams_requested_t: float | None = None
        self._streams_requests = 0
        self._last_hb_out: float | None = None
        self._heartbeats_since_request = 0
        self._pre_turns = 0
        # what others did (onboard.operator reads and clears these each turn)
        self.mode_changes: list[tuple[float | None, str | None, str]] = []  # (vehicle t, old, new), HEARTBEAT
        self.arm_changes: list[tuple[float | None, bool]] = []  # (vehicle t, armed), HEARTBEAT
        self.gcs_commands: list = []  # COMMAND_LONG / COMMAND_INT addressed to us (our sysid and compid)
        self.gcs_seen: deque[tuple[float | None, int, int, str, int | None]] = deque(maxlen=20)
        # ↑ (t, sysid, compid, message type, command or mode) of operator messages to the autopilot

    # ---------------------------------------------------------------------------------------------------------
    @property
    def mode(self) -> str | None:
        return None if self.custom_mode is None else MODE_NAMES.get(self.custom_mode, str(self.custom_mode))

    @property
    def position_ready(self) -> bool:
        """A 3-D GNSS fix and a global position: the mission may try to arm (ArduCopter may still refuse)."""
        return self.lat is not None and self.fix_type >= 3

    def poll(self, max_messages: int = 10000) -> list:
        """Read everything that has arrived (never blocks). Returns the vehicle's messages in arrival order."""
        out = []
        self.n_received_turn = 0
        for m in self._incoming(max_messages):
            t = m.get_type()
            if t == "BAD_DATA":
                continue
            if self.target_system is None:
                if t != "HEARTBEAT" or m.autopilot == mav.MAV_AUTOPILOT_INVALID or m.type == mav.MAV_TYPE_GCS:
                    continue
                self.target_system, self.target_component = m.get_srcSystem(), m.get_srcComponent()
            if m.get_srcSystem() != self.target_system or m.get_srcComponent() == self.mission.mavlink.source_component:
                if self._from_other(t, m) and self.on_receive is not None:
                    self.on_receive(m)
                continue
            if t == "HEARTBEAT" and m.get_srcComponent() != self.target_component:
                continue  # another component of the vehicle (gimbal, camera, us)
            self._handle(t, m)
            out.append(m)
            if self.on_receive is not None:
                self.on_receive(m)
        self.n_received += len(out)
        self.n_received_turn = len(out)
        return out

    def _incoming(self, max_messages: int):
        """The messages that have arrived, in order (never blocks).

        A TCP link (the harness's and the usual companion-computer link) is drained with few large reads and one
        ``parse_buffer``, each message then given to pymavlink's ``post_message`` as ``recv_msg`` does: the same
        messages and connection state as ``max_messages`` ``recv_msg`` calls, without their two socket reads and
        byte-at-a-time framing per message. Other links (serial, UDP, logging connections) use ``recv_msg``.
        """
        conn = self.conn
        if isinstance(conn, mavutil.mavtcp) and not conn.logfile and not conn.logfile_raw:
            parts = []
            while True:
                try:
                    data = conn.recv(1 << 16)
                except (OSError, ConnectionError):
                    break
                if not data:
                    break
                if conn.first_byte:
                    conn.auto_mavlink_version(data)
                parts.append(data)
            if parts:
                try:
                    msgs = conn.mav.parse_buffer(b"".join(parts)) or []
                except Exception:  # noqa: BLE001 - as recv_msg: garbage ends this turn's reading, never the flight
                    msgs = []
                for m in msgs:
                    conn.post_message(m)
                    yield m
            return
        for _ in range(max_messages):
            try:
                m = conn.recv_msg()
            except (OSError, ConnectionError):
                return
            if m is None:
                return
            yield m

    def handle(self, msg_type: str, m) -> None:
        """Update the state from one message (``m`` needs only the fields, e.g. a logged ``/mavlink/in`` dict as a
        namespace): what :meth:`poll` does for each message; public for replaying a flight log."""
        self._handle(msg_type, m)

    def _handle(self, t: str, m) -> None:
        tb = getattr(m, "time_boot_ms", None)
        if tb is not None and t in _TIMED:
            ts = tb / 1000.0
            if self.time_s is None or ts > self.time_s:
                self.time_s = ts
        if t == "HEARTBEAT":
            mode, armed = int(m.custom_mode), bool(m.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            if self.heartbeat_seen:  # the first HEARTBEAT is the baseline, not a change
                if mode != self.custom_mode:
                    self.mode_changes.append((self.time_s, self.mode, MODE_NAMES.get(mode, str(mode))))
                if armed != self.armed:
                    self.arm_changes.append((self.time_s, armed))
            self.heartbeat_seen = True
            self.custom_mode = mode
            self.armed = armed
            self.system_status = int(m.system_status)
            self._heartbeats_since_request += 1
        elif t == "GLOBAL_POSITION_INT":
            if m.lat == 0 and m.lon == 0:
                return
            self.lat, self.lon = m.lat * 1e-7, m.lon * 1e-7
            self.alt_amsl = m.alt * 1e-3
            self.rel_alt = m.relative_alt * 1e-3
            self.vel_ned = (m.vx * 0.01, m.vy * 0.01, m.vz * 0.01)
            e, n = self.mission.area.to_enu(self.lat, self.lon)
            self.enu = (float(e), float(n), self.rel_alt)
            ts = m.time_boot_ms / 1000.0
            if self._pos.append((ts, self.enu[0], self.enu[1], self.enu[2], self.vel_ned[1], self.vel_ned[0],
                                 -self.vel_ned[2])):  # fmt: skip
                self.last_position_t = ts
        elif t == "ATTITUDE":
            self._on_attitude(m.time_boot_ms / 1000.0, float(m.roll), float(m.pitch), float(m.yaw))
        elif t == "GPS_RAW_INT":
            self.fix_type, self.satellites = int(m.fix_type), int(m.satellites_visible)
        elif t == "SYS_STATUS":
            self.battery_pct = None if m.battery_remaining < 0 else float(m.battery_remaining)
            self.voltage_v = None if m.voltage_battery in (0, 65535) else m.voltage_battery / 1000.0
        elif t == "BATTERY_STATUS":
            if m.battery_remaining >= 0:
                self.battery_pct = float(m.battery_remaining)
        elif t == "HOME_POSITION":
            self.home = (m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3)
        elif t == "EXTENDED_SYS_STATE":
            self.landed_state = int(m.landed_state)
        elif t == "STATUSTEXT":
            self.statustext.append(str(m.text).rstrip("\x00"))
            self.statustext_t = self.time_s
        elif t == "COMMAND_ACK":
            if not self._for_us(m):
                return  # a router shows us the autopilot's answers to ground stations too
            c = self.commands.get(int(m.command))
            if c is not None and c.status in ("pending", "in_progress"):
                c.result = int(m.result)
                c.status = _RESULTS.get(c.result, f"result_{c.result}")

    def _for_us(self, m) -> bool:
        """A message whose target (if it has one; 0 = broadcast) is our system and component."""
        mc = self.mission.mavlink
        return getattr(m, "target_system", 0) in (0, mc.source_system) and getattr(m, "target_component", 0) in (
            0, mc.source_component)  # fmt: skip

    def _from_other(self, t: str, m) -> bool:
        """A message from someone other than the autopilot (a ground station, through the router): commands
        addressed to our component (and MAV_CMD_DO_PAUSE_CONTINUE broadcast to the vehicle's components, as
        MAVProxy's ``long`` sends it) are queued in :attr:`gcs_commands`; operator commands to the autopilot (mode,
        reposition, arm, RTL, land) are remembered in :attr:`gcs_seen` to tell who changed the mode."""
        mc = self.mission.mavlink
        if m.get_srcSystem() == mc.source_system and m.get_srcComponent() == mc.source_component:
            return False  # our own message echoed back
        if t in ("COMMAND_LONG", "COMMAND_INT"):
            to_us = m.target_component == mc.source_component or (
                m.target_component == 0 and int(m.command) == mav.MAV_CMD_DO_PAUSE_CONTINUE)  # fmt: skip
            if m.target_system == mc.source_system and to_us:  # component 0: every component of the vehicle
                self.gcs_commands.append(m)
                return True
            to_autopilot = m.target_system in (0, self.target_system) and m.target_component in (0, 1)
            if to_autopilot and int(m.command) in _OPERATOR_COMMANDS:
                self.gcs_seen.append((self.time_s, m.get_srcSystem(), m.get_srcComponent(), t, int(m.command)))
                return True
        elif t == "SET_MODE" and m.target_system in (0, self.target_system):
            self.gcs_seen.append((self.time_s, m.get_srcSystem(), m.get_srcComponent(), t, int(m.custom_mode)))
            return True
        return False

    def _on_attitude(self, ts: float, roll: float, pitch: float, yaw: float) -> None:
        self.attitude = (roll, pitch, yaw)
        last = self._att.last()
        if last is not None and ts > last[0]:  # unwrap: the interpolation must not sweep through ±π the long way
            yaw = last[3] + (yaw - last[3] + np.pi) % (2 * np.pi) - np.pi
        self._att.append((ts, roll, pitch, yaw))

    def attitudes_at(self, times: np.ndarray, max_gap_s: float = 0.6) -> np.ndarray:
        """(N, 3) roll, pitch, yaw (rad, yaw wrapped to (−π, π]) at vehicle ``times``, interpolated in the ATTITUDE
        history; held for up to ``max_gap_s`` beyond its ends; NaN rows where unknown."""
        times = np.asarray(times, float)
        out = np.full((times.size, 3), np.nan)
        arr = self._att.rows
        if arr.shape[0] == 0 or times.size == 0:
            return out
        ts = arr[:, 0]
        ok = (times >= ts[0] - max_gap_s) & (times <= ts[-1] + max_gap_s)
        for k in range(3):
            out[ok, k] = np.interp(times[ok], ts, arr[:, k + 1])
        out[ok, 2] = (out[ok, 2] + np.pi) % (2 * np.pi) - np.pi
        return out

    # ---------------------------------------------------------------------------------------------------------
    def position_at(self, t: float, max_extrapolation_s: float = 0.6) -> tuple[float, float, float] | None:
        """UAV (east, north, up) m at vehicle time ``t``, linearly interpolated in the telemetry history.

        Beyond the newest sample it extrapolates with the reported velocity for up to ``max_extrapolation_s``
        (the telemetry period); before the oldest or further ahead it returns None.
        """
        arr = self.history()
        if arr.shape[0] == 0:
            return None
        ts = arr[:, 0]
        if t > ts[-1]:
            dt = t - ts[-1]
            if dt > max_extrapolation_s:
                return None
            r = arr[-1]
            return (r[1] + r[4] * dt, r[2] + r[5] * dt, r[3] + r[6] * dt)
        if t < ts[0]:
            return None
        return tuple(float(np.interp(t, ts, arr[:, k])) for k in (1, 2, 3))

    def positions_at(self, times: np.ndarray, max_extrapolation_s: float = 0.6) -> np.ndarray:
        """Vectorised :meth:`position_at`: (N, 3) array, NaN rows where unknown."""
        times = np.asarray(times, float)
        out = np.full((times.size, 3), np.nan)
        arr = self.history()
        if arr.shape[0] == 0 or times.size == 0:
            return out
        ts = arr[:, 0]
        inside = (times >= ts[0]) & (times <= ts[-1])
        for k in range(3):
            out[inside, k] = np.interp(times[inside], ts, arr[:, k + 1])
        ahead = (times > ts[-1]) & (times - ts[-1] <= max_extrapolation_s)
        if ahead.any():
            dt = times[ahead] - ts[-1]
            r = arr[-1]
            out[ahead] = np.column_stack([r[1] + r[4] * dt, r[2] + r[5] * dt, r[3] + r[6] * dt])
        return out

    def history(self) -> np.ndarray:
        """(N, 7) array of (t, e, n, u, ve, vn, vu)."""
        return self._pos.rows

    # ---------------------------------------------------------------------------------------------------------
    def _send(self, msg) -> None:
        try:
            self.conn.mav.send(msg)
        except (OSError, ConnectionError):
            return  # the link is down: retries and the mission's timeouts take care of it
        if self.on_send is not None:
            self.on_send(msg)

    def send(self, msg) -> None:
        """Send any MAVLink message on our link (the router shows it to every ground station)."""
        self._send(msg)

    def ack(self, cmd, result: int) -> None:
        """COMMAND_ACK for a ground station's command ``cmd`` (a pymavlink COMMAND_LONG/INT) addressed to us."""
        self._send(mav.MAVLink_command_ack_message(int(cmd.command), result, 0, 0, cmd.get_srcSystem(),
                                                   cmd.get_srcComponent()))  # fmt: skip

    def command(self, command: int, *params: float, now: float | None) -> CommandState:
        """Send COMMAND_LONG (up to 7 params); its ACK is matched by command id in :meth:`poll`."""
        p = tuple(float(x) for x in params) + (0.0,) * (7 - len(params))
        c = CommandState(command, p, now)
        self.commands[command] = c
        self._send_command(c, confirmation=0)
        return c

    def _send_command(self, c: CommandState, confirmation: int) -> None:
        if self.target_system is None:
            return
        self._send(
            mav.MAVLink_command_long_message(
                self.target_system, self.target_component, c.command, confirmation, *c.params
            )
        )

    def command_status(self, command: int) -> str | None:
        c = self.commands.get(command)
        return None if c is None else c.status

    def set_mode(self, name: str, now: float) -> CommandState:
        return self.command(
            mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, COPTER_MODES[name], now=now
        )

    def arm(self, now: float) -> CommandState:
        return self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, now=now)

    def takeoff(self, altitude_m: float, now: float) -> CommandState:
        # param4 (yaw) 0: ArduCopter ignores it for a GUIDED take-off; some stacks refuse NaN
        return self.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, altitude_m, now=now)

    def change_speed(self, speed_m_s: float, now: float) -> CommandState:
        return self.command(mav.MAV_CMD_DO_CHANGE_SPEED, 1, speed_m_s, -1, now=now)

    def goto(self, east: float, north: float, altitude_m: float) -> None:
        """GUIDED position target (east, north m about the mission origin, altitude m above home); no ACK."""
        if self.target_system is None:
            return
        lat, lon = self.mission.area.to_geodetic(east, north)
        tb = 0 if self.time_s is None else int(self.time_s * 1000) & 0xFFFFFFFF
        self._send(
            mav.MAVLink_set_position_target_global_int_message(
                tb, self.target_system, self.target_component, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                POSITION_ONLY_MASK, int(round(lat * 1e7)), int(round(lon * 1e7)), float(altitude_m),
                0, 0, 0, 0, 0, 0, 0, 0,
            )
        )  # fmt: skip

    def request_streams(self, now: float | None) -> None:
        """Ask for the telemetry we use: SET_MESSAGE_INTERVAL, and from the second request on also
        REQUEST_DATA_STREAM (older ArduPilot)."""
        if self.target_system is None:
            return
        mc = self.mission.mavlink
        pos_us = 1e6 / mc.position_rate_hz
        st_us = 1e6 / mc.status_rate_hz
        for msg_id, us in (
            (mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, pos_us), (mav.MAVLINK_MSG_ID_ATTITUDE, pos_us),
            (mav.MAVLINK_MSG_ID_GPS_RAW_INT, st_us),
            (mav.MAVLINK_MSG_ID_SYS_STATUS, st_us), (mav.MAVLINK_MSG_ID_SYSTEM_TIME, st_us),
            (mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, st_us), (mav.MAVLINK_MSG_ID_HOME_POSITION, 1e6),
        ):  # fmt: skip
            self._send(
                mav.MAVLink_command_long_message(
                    self.target_system, self.target_component, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, us,
                    0, 0, 0, 0, 0,
                )
            )  # fmt: skip
        # REQUEST_DATA_STREAM (whole stream groups, more traffic) only if SET_MESSAGE_INTERVAL did not do it
        legacy = self._streams_requests >= 1
        for stream, rate in ((mav.MAV_DATA_STREAM_POSITION, mc.position_rate_hz),
                             (mav.MAV_DATA_STREAM_EXTRA1, mc.position_rate_hz),
                             (mav.MAV_DATA_STREAM_EXTENDED_STATUS, mc.status_rate_hz)) if legacy else ():  # fmt: skip
            self._send(
                mav.MAVLink_request_data_stream_message(
                    self.target_system, self.target_component, stream, max(1, int(round(rate))), 1
                )
            )
        self._streams_requested_t = now
        self._streams_requests += 1
        self._heartbeats_since_request = 0

    def service(self, now: float | None) -> None:
        """Once per turn: heartbeat out (1 Hz), stream requests until positions flow, command retries.

        ``now`` is the onboard clock (vehicle time, extrapolated over link loss), or None before any vehicle
        time is known — then the vehicle's own 1 Hz HEARTBEAT paces the stream requests.
        """
        if self.target_system is None:
            # nobody heard yet: announce ourselves every few turns (a udpout/tcp peer learns our address)
            self._pre_turns += 1
            if self._pre_turns % 5 == 1:
                self._heartbeat_out()
            return
        if now is None:
            if self._streams_requests == 0 or self._heartbeats_since_request >= 2:
                self._heartbeat_out()
                self.request_streams(None)
            return
        if self._last_hb_out is None or now - self._last_hb_out >= 1.0 or now < self._last_hb_out:
            self._heartbeat_out()
            self._last_hb_out = now
        stale = self.last_position_t is None or (self.time_s is not None and self.time_s - self.last_position_t > 3.0)
        if stale and (self._streams_requested_t is None or now - self._streams_requested_t >= 3.0):
            self.request_streams(now)
        f = self.mission.flight
        for c in self.commands.values():
            if c.sent_t is None:  # sent before vehicle time was known
                c.sent_t = now
            if c.status == "pending" and now - c.sent_t >= f.command_timeout_s:
                if c.attempts > f.command_retries:
                    c.status = "timeout"
                    continue
                c.attempts += 1
                c.sent_t = now
                self._send_command(c, confirmation=min(c.attempts - 1, 255))

    def _heartbeat_out(self) -> None:
        self._send(
            mav.MAVLink_heartbeat_message(
                mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE, 3
            )
        )

    def close(self) -> None:
        try:
            self.conn.close()
        except Exception:  # noqa: BLE001 - closing a dead link must not raise
            pass
