"""ArduCopter-compatible MAVLink 2 endpoint (pymavlink ``ardupilotmega`` dialect) over TCP and UDP.

Behaves like ArduCopter SITL towards any client: sysid 1 / compid 1, HEARTBEAT at 1 Hz and STATUSTEXT
unasked, every other stream only once asked — by REQUEST_DATA_STREAM (ArduPilot's stream groups), by
MAV_CMD_SET_MESSAGE_INTERVAL, or by the ``SR0_*`` (alias ``MAV1_*``) stream-rate parameters; commands answered
with COMMAND_ACK; the mission protocol (upload, download, clear, set current, MISSION_CURRENT,
MISSION_ITEM_REACHED); the parameter protocol over the autopilot's :class:`sitl.params.Params`.  Anything unknown,
malformed or out of range is answered (UNSUPPORTED / DENIED / FAILED) or dropped, never raised.
Timestamps are simulation time.

Transports (all non-blocking; drained by :meth:`MavlinkEndpoint.poll`):

* TCP server (default 5760), several clients at once: pymavlink ``tcp:127.0.0.1:5760``, MAVSDK
  ``tcpout://127.0.0.1:5760``.
* UDP listener (``udp_ports``): replies to every address that sent to it (each is its own link), like
  ArduPilot's ``udpin``: pymavlink ``udpout:127.0.0.1:PORT`` (send a heartbeat first).
* UDP out (``udp_out``, like ArduPilot's ``--out``): sends to HOST:PORT from its own socket and accepts the
  replies: pymavlink ``udpin:127.0.0.1:PORT`` or ``udp:127.0.0.1:PORT``, MAVSDK ``udpin://127.0.0.1:PORT``.
"""

from __future__ import annotations

import math
import socket
from collections import deque
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from . import pilot_input
from .autopilot import (
    ACCEPTED,
    DENIED,
    FAILED,
    MODE_NAMES,
    MODES,
    UNSUPPORTED,
    Autopilot,
    MissionItem,
)
from .params import FIRMWARE_VERSION, RELEASE

M = mavlink
EPOCH_UNIX_S = 1_765_000_000  # SYSTEM_TIME: a fixed epoch plus simulation time (deterministic)

# ArduCopter's stream groups (GCS_Mavlink.cpp) restricted to what we produce; MAV_DATA_STREAM ids.
STREAM_GROUPS: dict[str, tuple[int, tuple[int, ...]]] = {
    "RAW_SENS": (M.MAV_DATA_STREAM_RAW_SENSORS, (M.MAVLINK_MSG_ID_RAW_IMU, M.MAVLINK_MSG_ID_SCALED_PRESSURE)),
    "EXT_STAT": (M.MAV_DATA_STREAM_EXTENDED_STATUS, (
        M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_POWER_STATUS, M.MAVLINK_MSG_ID_MEMINFO,
        M.MAVLINK_MSG_ID_MISSION_CURRENT, M.MAVLINK_MSG_ID_GPS_RAW_INT, M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT,
        M.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT)),
    "RC_CHAN": (M.MAV_DATA_STREAM_RC_CHANNELS, (M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, M.MAVLINK_MSG_ID_RC_CHANNELS)),
    "RAW_CTRL": (M.MAV_DATA_STREAM_RAW_CONTROLLER, ()),
    "POSITION": (M.MAV_DATA_STREAM_POSITION, (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                              M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)),
    "EXTRA1": (M.MAV_DATA_STREAM_EXTRA1, (M.MAVLINK_MSG_ID_ATTITUDE,)),
    "EXTRA2": (M.MAV_DATA_STREAM_EXTRA2, (M.MAVLINK_MSG_ID_VFR_HUD,)),
    "EXTRA3": (M.MAV_DATA_STREAM_EXTRA3, (
        M.MAVLINK_MSG_ID_AHRS, M.MAVLINK_MSG_ID_SYSTEM_TIME, M.MAVLINK_MSG_ID_BATTERY_STATUS,
        M.MAVLINK_MSG_ID_EKF_STATUS_REPORT, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, M.MAVLINK_MSG_ID_VIBRATION)),
}
GROUP_BY_STREAM_ID = {sid: name for name, (sid, _) in STREAM_GROUPS.items()}

GUIDED_LIKE = {"AUTO", "GUIDED", "LOITER", "RTL", "BRAKE"}
MAX_OUT_BUFFER = 1 << 20
MAX_UDP_PEERS = 16
BANNER = (f"{RELEASE} (lawn-hil SITL)", "JSBSim F450 lawn-hil", "Frame: QUAD/X")
UINT16_MAX = 65535


class Link:
    """One peer (a TCP client or a UDP address): its own parser, sequence numbers and stream schedule."""

    def __init__(self, name: str, sender: Callable[[bytes], None], sysid: int):
        self.name = name
        self.sender = sender
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.mav.robust_parsing = True
        self.intervals: dict[int, float] = {}  # msg id -> interval s
        self.next_due: dict[int, float] = {}
        self.param_queue: deque = deque()
        self.closed = False

    def send(self, msg) -> bytes:
        buf = msg.pack(self.mav)
        self.sender(buf)
        return buf


class MavlinkEndpoint:
    """The MAVLink side of the SITL vehicle.  ``poll(t)`` drains input; ``service(t)`` sends what is due.

    Parameters
    ----------
    autopilot : Autopilot
    tcp_port : int or None
        TCP server port (None: no TCP).  0 picks a free port (see ``tcp_address``).
    udp_ports : sequence of int
        UDP ports to listen on (replying to senders).  0 picks a free port (see ``udp_addresses``).
    udp_out : sequence of (host, port)
        Addresses to stream to, like ArduPilot's ``--out``.
    bind : str
        Address to bind (default 127.0.0.1).
    on_mavlink : callable(t, "in"|"out", bytes), optional
        Called with every raw MAVLink packet received or sent.
    epoch_unix_s : int
        Unix time of sim time 0 for SYSTEM_TIME (a scenario constant; never the wall clock).
    """

    def __init__(self, autopilot: Autopilot, *, tcp_port: int | None = 5760, udp_ports=(), udp_out=(),
                 bind: str = "127.0.0.1", on_mavlink: Callable[[float, str, bytes], None] | None = None,
                 epoch_unix_s: int = EPOCH_UNIX_S):
        self.ap = autopilot
        self.epoch_unix_s = int(epoch_unix_s)
        self.on_mavlink = on_mavlink
        self.links: list[Link] = []
        self.t = 0.0
        self.sysid = int(autopilot.params["SYSID_THISMAV"])
        self.next_heartbeat = 0.0
        self.tcp = None
        self.tcp_clients: list[tuple[socket.socket, Link, bytearray]] = []
        self.udp_socks: list[tuple[socket.socket, dict]] = []
        self.mission_upload: dict | None = None
        self._wake = 0.0  # service() has nothing to do before this sim time (reset by any input)
        self.stats = {"in": 0, "out": 0, "bad": 0}
        self.closed = False
        if tcp_port is not None:
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((bind, int(tcp_port)))
            s.listen(8)
            s.setblocking(False)
            self.tcp = s
        self.tcp_address = self.tcp.getsockname() if self.tcp else None
        self.udp_addresses = []
        for port in udp_ports:
            s = self._udp_socket(bind, int(port))
            self.udp_socks.append((s, {}))
            self.udp_addresses.append(s.getsockname())
        for host, port in udp_out:
            s = self._udp_socket(bind, 0)
            peers: dict = {}
            self.udp_socks.append((s, peers))
            self._udp_link(s, peers, (host, int(port)))
        self.ap.params.listeners.append(self._on_param)
        for name in STREAM_GROUPS:
            rate = self.ap.params[f"SR0_{name}"]
            if rate:
                self._on_param(f"SR0_{name}", rate)

    @staticmethod
    def _udp_socket(bind: str, port: int) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 22)
        s.bind((bind, port))
        s.setblocking(False)
        return s

    def _udp_link(self, sock, peers, addr) -> Link:
        def sender(buf, sock=sock, addr=addr):
            try:
                sock.sendto(buf, addr)
            except OSError:
                pass
        link = Link(f"udp:{addr[0]}:{addr[1]}", sender, self.sysid)
        self._wake = 0.0
        self._apply_group_params(link)
        peers[addr] = link
        self.links.append(link)
        return link

    def _apply_group_params(self, link: Link):
        for name, (_sid, ids) in STREAM_GROUPS.items():
            rate = self.ap.params[f"SR0_{name}"]
            if rate:
                for mid in ids:
                    link.intervals[mid] = 1.0 / rate

    # ------------------------------------------------------------------ transport
    def close(self):
        if self.closed:
            return
        self.closed = True
        for sock, _link, _buf in self.tcp_clients:
            sock.close()
        if self.tcp:
            self.tcp.close()
        for s, _ in self.udp_socks:
            s.close()

    def poll(self, t: float) -> int:
        """Drain every socket and apply every message received; returns the number of messages handled."""
        self.t = t
        handled = 0
        if self.tcp:
            while True:
                try:
                    conn, addr = self.tcp.accept()
                except (BlockingIOError, OSError):
                    break
                conn.setblocking(False)
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                out = bytearray()
                link = Link(f"tcp:{addr[0]}:{addr[1]}", lambda b, out=out: self._queue_tcp(out, b), self.sysid)
                self._apply_group_params(link)
                self.tcp_clients.append((conn, link, out))
                self._wake = 0.0
                self.links.append(link)
            for conn, link, _out in list(self.tcp_clients):
                while not link.closed:
                    try:
                        data = conn.recv(65536)
                    except BlockingIOError:
                        break
                    except OSError:
                        data = b""
                    if not data:
                        self._drop_tcp(conn, link)
                        break
                    handled += self._feed(link, data)
        for sock, peers in self.udp_socks:
            while True:
                try:
                    data, addr = sock.recvfrom(65536)
                except (BlockingIOError, OSError):
                    break
                link = peers.get(addr)
                if link is None:
                    if len(peers) >= MAX_UDP_PEERS:  # forget the oldest sender (a fuzzer must not exhaust us)
                        gone = peers.pop(next(iter(peers)))
                        self.links = [lk for lk in self.links if lk is not gone]
                    link = self._udp_link(sock, peers, addr)
                handled += self._feed(link, data)
        self.flush()
        return handled

    def _queue_tcp(self, out: bytearray, buf: bytes):
        if len(out) + len(buf) <= MAX_OUT_BUFFER:  # a client that does not read loses messages, whole
            out += buf

    def _drop_tcp(self, conn, link):
        link.closed = True
        conn.close()
        self.tcp_clients = [c for c in self.tcp_clients if c[0] is not conn]
        self.links = [lk for lk in self.links if lk is not link]

    def flush(self):
        for conn, link, out in list(self.tcp_clients):
            if out:
                try:
                    n = conn.send(out)
                    del out[:n]
                except BlockingIOError:
                    pass
                except OSError:
                    self._drop_tcp(conn, link)

    def _feed(self, link: Link, data: bytes) -> int:
        try:
            msgs = link.mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some garbage even with robust parsing
            self.stats["bad"] += 1
            return 0
        n = 0
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.stats["bad"] += 1
                continue
            self.stats["in"] += 1
            self._wake = 0.0
            if self.on_mavlink:
                self.on_mavlink(self.t, "in", bytes(msg.get_msgbuf()))
            try:
                self._handle(link, msg)
            except Exception as exc:  # never let a request stop the simulator
                self.stats["bad"] += 1
                self._text(link, 4, f"Bad {msg.get_type()}: {type(exc).__name__}")
            n += 1
        return n

    def _send(self, link: Link, msg):
        if msg is None:  # nothing to report yet (e.g. HOME_POSITION before home is set)
            return
        try:
            buf = link.send(msg)
        except Exception:
            self.stats["bad"] += 1
            return
        self.stats["out"] += 1
        if self.on_mavlink:
            self.on_mavlink(self.t, "out", buf)

    def _broadcast(self, builder):
        for link in self.links:
            try:
                msg = builder(link)
            except Exception:
                self.stats["bad"] += 1
                continue
            self._send(link, msg)

    def _text(self, link: Link | None, severity: int, text: str):
        def b(lk):
            return lk.mav.statustext_encode(severity, text.encode()[:50], 0, 0)
        if link is None:
            self._broadcast(b)
        else:
            self._send(link, b(link))

    # ------------------------------------------------------------------ periodic output
    def service(self, t: float):
        """Send autopilot events, the 1 Hz heartbeat and every stream message due at sim time ``t``."""
        self.t = t
        ap = self.ap
        if t < self._wake and not ap.events:
            return
        while ap.events:
            ev = ap.events.popleft()
            kind = ev[0]
            if kind == "statustext":
                self._text(None, ev[1], ev[2])
            elif kind == "mission_reached":
                self._broadcast(lambda lk, s=ev[1]: lk.mav.mission_item_reached_encode(s))
            elif kind == "mission_current":
                self._broadcast(self._msg_mission_current)
            elif kind == "home":
                self._broadcast(self._msg_home_position)
        if t >= self.next_heartbeat:
            self.next_heartbeat = math.floor(t) + 1.0
            self._broadcast(self._msg_heartbeat)
        for link in self.links:
            if link.intervals:
                nd = link.next_due
                for mid, iv in link.intervals.items():
                    due = nd.get(mid, 0.0)
                    if t + 1e-9 >= due:
                        nd[mid] = max(due + iv, t) if due > 0 else t + iv
                        b = self._builders.get(mid)
                        if b is not None:
                            try:
                                msg = b(self, link)
                            except Exception:  # a state the builder cannot express must not stop the simulator
                                self.stats["bad"] += 1
                                continue
                            self._send(link, msg)
            for _ in range(min(len(link.param_queue), 10)):
                self._send(link, self._msg_param_value(link, link.param_queue.popleft()))
        wake = self.next_heartbeat
        for link in self.links:
            if link.param_queue:
                wake = 0.0
            for mid in link.intervals:
                d = link.next_due.get(mid, 0.0)
                if d < wake:
                    wake = d
        if self.mission_upload:
            wake = min(wake, self.mission_upload["t"] + 1.0 + 1e-6)
        self._wake = wake
        if self.mission_upload and t - self.mission_upload["t"] > 1.0:
            up = self.mission_upload
            if up["tries"] >= 5:
                self._send(up["link"], up["link"].mav.mission_ack_encode(up["sys"], up["comp"],
                                                                          M.MAV_MISSION_OPERATION_CANCELLED,
                                                                          up["type"]))
                self.mission_upload = None
            else:
                up["tries"] += 1
                self._request_item(up)
        self.flush()

    def _on_param(self, name: str, value: float):
        self._wake = 0.0
        if name.startswith("SR0_"):
            ids = STREAM_GROUPS.get(name[4:], (0, ()))[1]
            for link in self.links:
                for mid in ids:
                    if value > 0:
                        link.intervals[mid] = 1.0 / value
                    else:
                        link.intervals.pop(mid, None)
        elif name == "SYSID_THISMAV":
            self.sysid = int(value)
            for link in self.links:
                link.mav.srcSystem = self.sysid

    # ------------------------------------------------------------------ message builders
    def _tboot(self) -> int:
        return int(round(self.t * 1000.0)) & 0xFFFFFFFF

    def _msg_heartbeat(self, link):
        ap = self.ap
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED \
            | M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if ap.mode in GUIDED_LIKE:
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if ap.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        if ap.fs_gcs or ap.fs_batt_low or ap.fs_batt_crit:
            status = M.MAV_STATE_CRITICAL
        elif not ap.sensors.last_fix:
            status = M.MAV_STATE_BOOT
        else:
            status = M.MAV_STATE_STANDBY if ap.landed else M.MAV_STATE_ACTIVE
        return link.mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                         MODES[ap.mode], status)

    def _state(self):
        ap = self.ap
        lat, lon, alt = ap.global_of(*ap.pos)
        return lat, lon, alt

    def _msg_global_position_int(self, link):
        ap = self.ap
        lat, lon, alt = self._state()
        hdg = math.degrees(ap._psi()) % 360.0
        v = ap.vel
        return link.mav.global_position_int_encode(
            self._tboot(), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
            int(round(-ap.pos[2] * 1000)), _i16(v[0] * 100), _i16(v[1] * 100), _i16(v[2] * 100),
            int(round(hdg * 100)) % 36000)

    def _msg_local_position_ned(self, link):
        ap = self.ap
        p, v = ap.pos, ap.vel
        return link.mav.local_position_ned_encode(self._tboot(), p[0], p[1], p[2], v[0], v[1], v[2])

    def _msg_attitude(self, link):
        ap = self.ap
        return link.mav.attitude_encode(self._tboot(), ap._phi(), ap._theta(), _wrap(ap._psi()), ap._p(),
                                        ap._q(), ap._r())

    def _msg_gps_raw_int(self, link):
        f = self.ap.sensors.last_fix
        if f is None:
            return link.mav.gps_raw_int_encode(int(self.t * 1e6), 0, 0, 0, 0, UINT16_MAX, UINT16_MAX, UINT16_MAX,
                                               UINT16_MAX, 0)
        vn, ve, vd = f.vel_ned
        gs = math.hypot(vn, ve)
        cog = (math.degrees(math.atan2(ve, vn)) % 360.0) if gs > 0.2 else 0.0
        fixed = f.fix_type >= 3
        return link.mav.gps_raw_int_encode(
            int(round(f.t * 1e6)), f.fix_type, int(round(f.lat_deg * 1e7)) if fixed else 0,
            int(round(f.lon_deg * 1e7)) if fixed else 0, int(round(f.alt_m * 1000)) if fixed else 0,
            int(round(f.hdop * 100)), int(round(f.vdop * 100)), int(round(gs * 100)), int(round(cog * 100)),
            f.satellites, int(round(f.alt_m * 1000)), int(f.h_acc_m * 1000), int(f.v_acc_m * 1000), 300, 0)

    def _msg_vfr_hud(self, link):
        ap = self.ap
        v = ap.vel
        s = self.ap.fm
        thr = int(round(100 * sum(ap.motors) / 4))
        lat, lon, alt = self._state()
        return link.mav.vfr_hud_encode(math.hypot(v[0], v[1]), math.hypot(v[0], v[1]),
                                       int(math.degrees(ap._psi()) % 360), thr, alt, -v[2]) if s else None

    def _msg_sys_status(self, link):
        ap = self.ap
        b = ap.fm.battery
        present, enabled, health = ap.sensor_health()
        return link.mav.sys_status_encode(present, enabled, health, 150, int(b.voltage * 1000),
                                          int(b.current * 100), int(round(100 * b.soc)), 0, 0, 0, 0, 0, 0)

    def _msg_battery_status(self, link):
        b = self.ap.fm.battery
        mv = min(int(b.voltage * 1000), 65534)
        cells = [mv] + [UINT16_MAX] * 9
        return link.mav.battery_status_encode(0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 32767, cells,
                                              int(b.current * 100), int(b.consumed_mah),
                                              int(b.consumed_mah * 3.6 * 14.8 / 100), int(round(100 * b.soc)), 0,
                                              M.MAV_BATTERY_CHARGE_STATE_OK, [0, 0, 0, 0], 0, 0)

    def _msg_system_time(self, link):
        return link.mav.system_time_encode(int(self.epoch_unix_s * 1_000_000 + round(self.t * 1e6)), self._tboot())

    def _msg_home_position(self, link):
        if not self.ap.home_set:
            return None
        lat, lon, alt = self.ap.home
        return link.mav.home_position_encode(int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
                                             0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                             int(self.t * 1e6))

    def _msg_extended_sys_state(self, link):
        ap = self.ap
        if ap.landed:
            state = M.MAV_LANDED_STATE_ON_GROUND
        elif getattr(ap, "land_rate", None) is not None:
            state = M.MAV_LANDED_STATE_LANDING
        elif ap.takeoff_alt is not None and ap.rel_alt() < ap.takeoff_alt - 1.0:
            state = M.MAV_LANDED_STATE_TAKEOFF
        else:
            state = M.MAV_LANDED_STATE_IN_AIR
        return link.mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, state)

    def _msg_mission_current(self, link):
        ap = self.ap
        total = max(0, len(ap.mission) - 1)
        if total == 0:
            mstate = M.MISSION_STATE_NO_MISSION
        elif ap.mode == "AUTO":
            mstate = M.MISSION_STATE_COMPLETE if ap.mission_seq >= len(ap.mission) else M.MISSION_STATE_ACTIVE
        else:
            mstate = M.MISSION_STATE_NOT_STARTED if ap.mission_seq <= 1 else M.MISSION_STATE_PAUSED
        seq = min(ap.mission_seq, max(0, len(ap.mission) - 1))
        return link.mav.mission_current_encode(seq, total, mstate, 1 if ap.mode == "AUTO" else 0)

    def _msg_raw_imu(self, link):
        """RAW_IMU as ArduPilot scales it: specific force in milli-g, rates in mrad/s, field in milligauss."""
        ap = self.ap
        if not hasattr(self, "_acc"):
            g = ap.fm.getter
            self._acc = tuple(g(f"accelerations/a-pilot-{a}-ft_sec2") for a in "xyz")
        k = 0.3048 * 1000.0 / 9.80665
        ax, ay, az = (f() * k for f in self._acc)
        psi = ap._psi()
        return link.mav.raw_imu_encode(int(self.t * 1e6), _i16(ax), _i16(ay), _i16(az), _i16(ap._p() * 1000),
                                       _i16(ap._q() * 1000), _i16(ap._r() * 1000), _i16(220 * math.cos(psi)),
                                       _i16(-220 * math.sin(psi)), 420)

    def _msg_scaled_pressure(self, link):
        alt = self.ap.global_of(*self.ap.pos)[2]
        press = 1013.25 * (1 - 2.25577e-5 * alt) ** 5.25588
        return link.mav.scaled_pressure_encode(self._tboot(), press, 0.0, 2000)

    def _msg_power_status(self, link):
        return link.mav.power_status_encode(5000, 0, M.MAV_POWER_STATUS_BRICK_VALID | M.MAV_POWER_STATUS_USB_CONNECTED)

    def _msg_meminfo(self, link):
        return link.mav.meminfo_encode(65535, 65535, 131072)

    def _msg_nav_controller_output(self, link):
        ap = self.ap
        tp = ap.tgt_pos or ap.pos
        dist = math.hypot(tp[0] - ap.pos[0], tp[1] - ap.pos[1])
        bearing = int(math.degrees(math.atan2(tp[1] - ap.pos[1], tp[0] - ap.pos[0])))
        return link.mav.nav_controller_output_encode(math.degrees(ap.roll_d), math.degrees(ap.pitch_d),
                                                     int(math.degrees(_wrap(ap.tgt_yaw))), bearing,
                                                     min(int(dist), 65535),
                                                     tp[2] - ap.pos[2], 0.0, 0.0)

    def _msg_position_target_global_int(self, link):
        ap = self.ap
        tp = ap.tgt_pos or ap.pos
        lat, lon, alt = ap.global_of(*tp)
        return link.mav.position_target_global_int_encode(
            self._tboot(), M.MAV_FRAME_GLOBAL_INT, 0b1111111111111000, int(lat * 1e7), int(lon * 1e7), alt,
            0, 0, 0, 0, 0, 0, ap.tgt_yaw, 0)

    def _msg_servo_output_raw(self, link):
        m = [int(1000 + 1000 * x) for x in self.ap.motors]
        return link.mav.servo_output_raw_encode(int(self.t * 1e6) & 0xFFFFFFFF, 0, *m, 0, 0, 0, 0)

    def _msg_rc_channels(self, link):
        ch = self.ap.pilot.channels(self.t)  # h-simfx: the receiver and overrides (sitl/pilot_input.py)
        if ch is not None:
            return link.mav.rc_channels_encode(self._tboot(), len(ch), *ch, *([UINT16_MAX] * (18 - len(ch))), 255)
        return link.mav.rc_channels_encode(self._tboot(), 0, *([UINT16_MAX] * 18), 255)

    def _msg_ahrs(self, link):
        return link.mav.ahrs_encode(0, 0, 0, 0, 0, 0, 0)

    def _msg_ekf_status_report(self, link):
        ok = self.ap.ekf_ok
        flags = 0x3FF if ok else (M.EKF_ATTITUDE | M.EKF_VELOCITY_VERT | M.EKF_POS_VERT_ABS)
        return link.mav.ekf_status_report_encode(flags, 0.1, 0.1, 0.1, 0.0, 0.0, 0.0)

    def _msg_vibration(self, link):
        return link.mav.vibration_encode(int(self.t * 1e6), 0.5, 0.5, 0.5, 0, 0, 0)

    def _msg_autopilot_version(self, link):
        caps = (M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY | M.MAV_PROTOCOL_CAPABILITY_COMPASS_CALIBRATION)
        return link.mav.autopilot_version_encode(caps, FIRMWARE_VERSION, 0, 0, 0, b"\0" * 8, b"\0" * 8, b"\0" * 8,
                                                 0x1209, 0x5740, 0x4C41574E, b"\0" * 18)

    _builders = {
        M.MAVLINK_MSG_ID_HEARTBEAT: _msg_heartbeat,
        M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _msg_global_position_int,
        M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _msg_local_position_ned,
        M.MAVLINK_MSG_ID_ATTITUDE: _msg_attitude,
        M.MAVLINK_MSG_ID_GPS_RAW_INT: _msg_gps_raw_int,
        M.MAVLINK_MSG_ID_VFR_HUD: _msg_vfr_hud,
        M.MAVLINK_MSG_ID_SYS_STATUS: _msg_sys_status,
        M.MAVLINK_MSG_ID_BATTERY_STATUS: _msg_battery_status,
        M.MAVLINK_MSG_ID_SYSTEM_TIME: _msg_system_time,
        M.MAVLINK_MSG_ID_HOME_POSITION: _msg_home_position,
        M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _msg_extended_sys_state,
        M.MAVLINK_MSG_ID_MISSION_CURRENT: _msg_mission_current,
        M.MAVLINK_MSG_ID_RAW_IMU: _msg_raw_imu,
        M.MAVLINK_MSG_ID_SCALED_PRESSURE: _msg_scaled_pressure,
        M.MAVLINK_MSG_ID_POWER_STATUS: _msg_power_status,
        M.MAVLINK_MSG_ID_MEMINFO: _msg_meminfo,
        M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT: _msg_nav_controller_output,
        M.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT: _msg_position_target_global_int,
        M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: _msg_servo_output_raw,
        M.MAVLINK_MSG_ID_RC_CHANNELS: _msg_rc_channels,
        M.MAVLINK_MSG_ID_AHRS: _msg_ahrs,
        M.MAVLINK_MSG_ID_EKF_STATUS_REPORT: _msg_ekf_status_report,
        M.MAVLINK_MSG_ID_VIBRATION: _msg_vibration,
        M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: _msg_autopilot_version,
    }

    def _msg_param_value(self, link, name):
        idx = self.ap.params.names.index(name)
        ptype = self.ap.params.mav_type(name)
        return link.mav.param_value_encode(name.encode(), self.ap.params[name], ptype, len(self.ap.params.names),
                                           idx)

    # ------------------------------------------------------------------ input handling
    def _for_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.sysid) and tc in (0, 1)

    def _handle(self, link: Link, msg):
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            self.ap.heartbeat(msg.get_srcSystem())
            return
        if not self.ap.accept_packet(msg.get_srcSystem()):
            return
        if hasattr(msg, "target_system") and not self._for_us(msg):
            return
        if mtype in pilot_input.HANDLERS:  # h-simfx: RC_CHANNELS_OVERRIDE, MANUAL_CONTROL (sitl/pilot_input.py)
            return pilot_input.HANDLERS[mtype](self.ap, msg, self.t)
        h = getattr(self, f"_on_{mtype.lower()}", None)
        if h is not None:
            h(link, msg)

    def _ack(self, link, msg, command, result, text=None):
        if text:
            self._text(link, 3 if result else 6, text)
        self._send(link, link.mav.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(),
                                                      msg.get_srcComponent()))

    def _on_set_mode(self, link, msg):
        name = MODE_NAMES.get(msg.custom_mode)
        if name is None or not msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self._ack(link, msg, M.MAV_CMD_DO_SET_MODE, UNSUPPORTED)
            return
        res, text = self.ap.set_mode(name)
        self._ack(link, msg, M.MAV_CMD_DO_SET_MODE, res, text)

    def _on_request_data_stream(self, link, msg):
        rate = msg.req_message_rate if msg.start_stop else 0
        if not 0 <= rate <= 50:
            return
        names = list(STREAM_GROUPS) if msg.req_stream_id == M.MAV_DATA_STREAM_ALL else \
            [GROUP_BY_STREAM_ID.get(msg.req_stream_id)]
        for name in names:
            if name is None:
                continue
            for mid in STREAM_GROUPS[name][1]:
                if rate > 0:
                    link.intervals[mid] = 1.0 / rate
                    link.next_due.pop(mid, None)
                else:
                    link.intervals.pop(mid, None)

    # -- parameters
    def _on_param_request_list(self, link, msg):
        for text in BANNER:  # ArduPilot sends its banner when a GCS fetches parameters
            self._text(link, 6, text)
        link.param_queue.extend(self.ap.params.names)

    def _on_param_request_read(self, link, msg):
        names = self.ap.params.names
        if msg.param_index >= 0:
            if msg.param_index < len(names):
                link.param_queue.append(names[msg.param_index])
            return
        name = self.ap.params.canonical(_pid(msg.param_id))
        if name in self.ap.params:
            self._send(link, self._msg_param_value(link, name))

    def _on_param_set(self, link, msg):
        name = self.ap.params.canonical(_pid(msg.param_id))
        ok, why = self.ap.params.set(name, msg.param_value)
        if name in self.ap.params:
            if not ok:
                self._text(link, 3, f"Param {name}: {why}")
            self._send(link, self._msg_param_value(link, name))  # ArduPilot answers with the value it holds
        else:
            self._text(link, 3, f"Param {name[:30]}: unknown")

    # -- commands
    def _on_command_long(self, link, msg):
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(link, msg, msg.command, p, None, M.MAV_FRAME_GLOBAL_RELATIVE_ALT)

    def _on_command_int(self, link, msg):
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        self._command(link, msg, msg.command, p, (msg.x, msg.y, msg.z), msg.frame)

    def _command(self, link, msg, cmd, p, ints, frame):
        ap = self.ap
        # NaN means "unchanged" for DO_REPOSITION's speed and yaw; everywhere else a NaN is refused
        checked = p[4:] if cmd == M.MAV_CMD_DO_REPOSITION else p
        if not all(math.isfinite(x) for x in checked):
            self._ack(link, msg, cmd, DENIED)
            return
        res, text = UNSUPPORTED, None
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = abs(p[1] - 21196) < 0.5
            if p[0] == 1:
                res, text = ap.arm(force)
            elif p[0] == 0:
                res, text = ap.disarm(force)
            else:
                res = DENIED
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            name = MODE_NAMES.get(int(p[1])) if int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED else None
            res, text = ap.set_mode(name) if name else (UNSUPPORTED, None)
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            res, text = ap.takeoff(p[6])
        elif cmd == M.MAV_CMD_NAV_LAND:
            res, text = ap.set_mode("LAND") if ap.armed else (FAILED, None)
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            res, text = ap.set_mode("RTL") if ap.armed else (FAILED, None)
        elif cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            res, text = ap.change_speed(p[1]) if p[1] > 0 else (DENIED, None)
        elif cmd == M.MAV_CMD_DO_REPOSITION:
            res, text = self._reposition(p, ints, frame)
        elif cmd == M.MAV_CMD_CONDITION_YAW:
            if not 0 <= p[0] <= 360:
                res = DENIED
            elif ap.mode in ("GUIDED", "AUTO") and ap.armed:
                yaw = math.radians(p[0])
                if p[3]:
                    yaw = ap._psi() + (math.radians(p[0]) * (-1 if p[2] < 0 else 1))
                ap.tgt_yaw, ap.yaw_fixed, ap.yaw_rate_cmd = yaw, True, None
                res = ACCEPTED
            else:
                res = FAILED
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            res = self._set_interval(link, int(p[0]), p[1])
        elif cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0])
            iv = link.intervals.get(mid)
            self._send(link, link.mav.message_interval_encode(mid, int(iv * 1e6) if iv else
                                                              (1_000_000 if mid == 0 else 0)))
            res = ACCEPTED
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            b = self._builders.get(int(p[0]))
            if b is None:
                res = UNSUPPORTED if int(p[0]) not in (M.MAVLINK_MSG_ID_PARAM_VALUE,) else DENIED
            else:
                res = ACCEPTED
                self._ack(link, msg, cmd, res)
                self._send(link, b(self, link))
                return
        elif cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(link, msg, cmd, ACCEPTED)
            self._send(link, self._msg_autopilot_version(link))
            return
        elif cmd == M.MAV_CMD_GET_HOME_POSITION:
            res = ACCEPTED if ap.home_set else FAILED
            if ap.home_set:
                self._ack(link, msg, cmd, res)
                self._send(link, self._msg_home_position(link))
                return
        elif cmd == M.MAV_CMD_DO_SET_HOME:
            if p[0] == 1:
                lat, lon, alt = ap.global_of(*ap.pos)
            else:
                lat, lon, alt = (ints[0] / 1e7, ints[1] / 1e7, ints[2]) if ints else (p[4], p[5], p[6])
            if -90 <= lat <= 90 and -180 <= lon <= 180 and (lat, lon) != (0, 0):
                res = DENIED  # home moves would shift the local frame; refuse like a locked home
            else:
                res = DENIED
        elif cmd == M.MAV_CMD_MISSION_START:
            if len(ap.mission) <= 1:
                res = FAILED
            else:
                ap.mission_seq = 1
                res, text = ap.set_mode("AUTO")
        else:
            res = UNSUPPORTED
        self._ack(link, msg, cmd, res, text)

    def _set_interval(self, link, mid: int, interval_us: float) -> int:
        if mid not in self._builders:
            return UNSUPPORTED
        if interval_us == -1:
            link.intervals.pop(mid, None)
            return ACCEPTED
        if interval_us == 0:
            default = {M.MAVLINK_MSG_ID_HEARTBEAT: 1.0}.get(mid)
            if default:
                link.intervals[mid] = default
            else:
                link.intervals.pop(mid, None)
            return ACCEPTED
        if interval_us < 0 or interval_us > 3.6e9:
            return DENIED
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            return DENIED
        link.intervals[mid] = max(interval_us / 1e6, 0.02)
        link.next_due.pop(mid, None)
        return ACCEPTED

    def _reposition(self, p, ints, frame):
        ap = self.ap
        if ints is None:
            lat, lon, alt = p[4], p[5], p[6]
        else:
            lat, lon, alt = ints[0] / 1e7, ints[1] / 1e7, float(ints[2])
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            return DENIED, None
        if ap.mode != "GUIDED":
            if int(p[1]) & 1:  # MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
                res, text = ap.set_mode("GUIDED")
                if res != ACCEPTED:
                    return res, text
            else:
                return FAILED, None
        rel = alt - ap.home[2] if frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT) else alt
        n, e, d = ap.ned_of(lat, lon, rel)
        if math.isfinite(p[0]) and p[0] > 0:
            ap.change_speed(p[0])
        yaw = math.radians(p[3]) if math.isfinite(p[3]) and p[3] != 0 else None
        return ap.goto(n, e, d, yaw)

    def _on_set_position_target_local_ned(self, link, msg):
        ap = self.ap
        m = msg.type_mask
        if msg.coordinate_frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED,
                                        M.MAV_FRAME_BODY_OFFSET_NED):
            return
        vals = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.yaw, msg.yaw_rate)
        if not all(math.isfinite(v) for v in vals):
            return
        yaw = None if m & 1024 else msg.yaw
        body = msg.coordinate_frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)
        if not m & 0b111:  # position
            x, y, z = msg.x, msg.y, msg.z
            if body:
                c, s = math.cos(ap._psi()), math.sin(ap._psi())
                x, y = c * x - s * y, s * x + c * y
            if msg.coordinate_frame != M.MAV_FRAME_LOCAL_NED:
                x, y, z = x + ap.pos[0], y + ap.pos[1], z + ap.pos[2]
            if max(abs(x), abs(y)) > 1e5 or abs(z) > 1e4:
                return
            ap.goto(x, y, z, yaw)
        elif not m & 0b111000:  # velocity
            vx, vy, vz = msg.vx, msg.vy, msg.vz
            if body:
                c, s = math.cos(ap._psi()), math.sin(ap._psi())
                vx, vy = c * vx - s * vy, s * vx + c * vy
            ap.set_velocity(vx, vy, vz, None if m & 2048 else msg.yaw_rate)

    def _on_set_position_target_global_int(self, link, msg):
        ap = self.ap
        m = msg.type_mask
        if msg.coordinate_frame not in (M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                        M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, M.MAV_FRAME_GLOBAL,
                                        M.MAV_FRAME_GLOBAL_RELATIVE_ALT):
            return
        if not all(math.isfinite(v) for v in (msg.alt, msg.vx, msg.vy, msg.vz, msg.yaw, msg.yaw_rate)):
            return
        yaw = None if m & 1024 else msg.yaw
        if not m & 0b111:
            lat, lon = msg.lat_int / 1e7, msg.lon_int / 1e7
            if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                return
            rel = msg.alt - ap.home[2] if msg.coordinate_frame in (M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL) \
                else msg.alt
            n, e, d = ap.ned_of(lat, lon, rel)
            if max(abs(n), abs(e)) > 1e5:
                return
            ap.goto(n, e, d, yaw)
        elif not m & 0b111000:
            ap.set_velocity(msg.vx, msg.vy, msg.vz, None if m & 2048 else msg.yaw_rate)

    def _on_timesync(self, link, msg):
        if msg.tc1 == 0:
            self._send(link, link.mav.timesync_encode(int(self.t * 1e9), msg.ts1))

    # -- mission protocol
    def _on_mission_count(self, link, msg):
        mtype = getattr(msg, "mission_type", 0)
        if mtype != M.MAV_MISSION_TYPE_MISSION:
            self._send(link, link.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                          M.MAV_MISSION_UNSUPPORTED, mtype))
            return
        if msg.count > 700:
            self._send(link, link.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                          M.MAV_MISSION_NO_SPACE, mtype))
            return
        if msg.count == 0:
            self.ap.mission = []
            self.ap.mission_seq = 0
            self._send(link, link.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                          M.MAV_MISSION_ACCEPTED, mtype))
            return
        self.mission_upload = {"link": link, "count": msg.count, "items": [], "t": self.t, "tries": 0,
                               "sys": msg.get_srcSystem(), "comp": msg.get_srcComponent(), "type": mtype}
        self._request_item(self.mission_upload)

    def _request_item(self, up):
        link = up["link"]
        self._send(link, link.mav.mission_request_int_encode(up["sys"], up["comp"], len(up["items"]), up["type"]))

    def _on_mission_item_int(self, link, msg, scale_ints=False):
        up = self.mission_upload
        if up is None or up["link"] is not link:
            self._send(link, link.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                          M.MAV_MISSION_OPERATION_CANCELLED, 0))
            return
        if msg.seq != len(up["items"]):
            self._request_item(up)
            return
        x, y = (int(round(msg.x * 1e7)), int(round(msg.y * 1e7))) if scale_ints else (msg.x, msg.y)
        vals = (msg.param1, msg.param2, msg.param3, msg.param4, msg.z)
        err = None
        if not all(math.isfinite(v) for v in vals):
            err = M.MAV_MISSION_INVALID
        elif msg.frame in (0, 3, 5, 6, 10, 11) and (abs(x) > 900_000_000 or abs(y) > 1_800_000_000):
            err = M.MAV_MISSION_INVALID_PARAM5_X if abs(x) > 900_000_000 else M.MAV_MISSION_INVALID_PARAM6_Y
        elif msg.frame not in (0, 2, 3, 5, 6, 10, 11):
            err = M.MAV_MISSION_UNSUPPORTED_FRAME
        if err is not None:
            self._send(link, link.mav.mission_ack_encode(up["sys"], up["comp"], err, up["type"]))
            self.mission_upload = None
            return
        up["items"].append(MissionItem(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue,
                                       msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z))
        up["t"] = self.t
        up["tries"] = 0
        if len(up["items"]) < up["count"]:
            self._request_item(up)
            return
        ap = self.ap
        ap.mission = up["items"]
        ap.mission_seq = 1 if len(ap.mission) > 1 else 0
        ap.mission_reached_sent = -1
        self.mission_upload = None
        self._send(link, link.mav.mission_ack_encode(up["sys"], up["comp"], M.MAV_MISSION_ACCEPTED, up["type"]))
        self._text(None, 6, f"Flight plan received ({len(ap.mission) - 1} items)")

    def _on_mission_item(self, link, msg):
        self._on_mission_item_int(link, msg, scale_ints=True)

    def _on_mission_request_list(self, link, msg):
        mtype = getattr(msg, "mission_type", 0)
        n = len(self.ap.mission) if mtype == M.MAV_MISSION_TYPE_MISSION else 0
        self._send(link, link.mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), n, mtype))

    def _on_mission_request_int(self, link, msg, legacy=False):
        ms = self.ap.mission
        if not 0 <= msg.seq < len(ms):
            self._send(link, link.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                          M.MAV_MISSION_INVALID_SEQUENCE, 0))
            return
        it = ms[msg.seq]
        if it.seq == 0:  # item 0 is home, as ArduPilot reports it
            lat, lon, alt = self.ap.home
            x, y, z, frame = int(round(lat * 1e7)), int(round(lon * 1e7)), alt, M.MAV_FRAME_GLOBAL
        else:
            x, y, z, frame = it.x, it.y, it.z, it.frame
        cur = 1 if msg.seq == self.ap.mission_seq else 0
        if legacy:
            m = link.mav.mission_item_encode(msg.get_srcSystem(), msg.get_srcComponent(), it.seq, frame, it.command,
                                             cur, it.autocontinue, it.param1, it.param2, it.param3, it.param4,
                                             x / 1e7, y / 1e7, z, 0)
        else:
            m = link.mav.mission_item_int_encode(msg.get_srcSystem(), msg.get_srcComponent(), it.seq, frame,
                                                 it.command, cur, it.autocontinue, it.param1, it.param2, it.param3,
                                                 it.param4, x, y, z, 0)
        self._send(link, m)

    def _on_mission_request(self, link, msg):
        self._on_mission_request_int(link, msg, legacy=True)

    def _on_mission_clear_all(self, link, msg):
        ap = self.ap
        if ap.mode == "AUTO" and ap.armed:
            self._send(link, link.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                          M.MAV_MISSION_DENIED, 0))
            return
        ap.mission = []
        ap.mission_seq = 0
        self._send(link, link.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(),
                                                      M.MAV_MISSION_ACCEPTED, getattr(msg, "mission_type", 0)))

    def _on_mission_set_current(self, link, msg):
        if self.ap.set_mission_current(msg.seq):
            self._broadcast(self._msg_mission_current)
        else:
            self._text(link, 3, "Mission: invalid sequence")

    def _on_mission_ack(self, link, msg):
        return


def _pid(param_id) -> str:
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", "replace")
    return param_id.split("\0", 1)[0].strip()


def _i16(v: float) -> int:
    return max(-32768, min(32767, int(round(v))))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi
