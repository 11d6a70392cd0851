"""A scripted ArduCopter-like peer speaking pymavlink over UDP, a lockstep fake SDR and a synthetic receiver.

The peer behaves like ArduCopter where the onboard mission depends on it: HEARTBEAT at 1 Hz unasked, other
streams only after SET_MESSAGE_INTERVAL / REQUEST_DATA_STREAM, arming refused (COMMAND_ACK + STATUSTEXT) until its
position estimate is ready, auto-disarm if take-off does not follow arming within 10 s, GUIDED position targets
flown kinematically at WPNAV speed (DO_CHANGE_SPEED), RTL = climb, return, descend, land, disarm. Faults: link
outages (both directions dropped) and a battery drain. ``LockstepSdr.rx()`` first lets the peer apply what it
has received, advances it by the capture interval (sending telemetry as it goes), then returns a buffer — the
harness's lockstep order (design.md, Time).
"""

from __future__ import annotations

import math
import socket
from dataclasses import dataclass

import numpy as np
import pymap3d
from pymavlink.dialects.v20 import ardupilotmega as mav

GUIDED, RTL, LAND, LOITER = 4, 6, 9, 5


class ScriptedCopter:
    def __init__(self, ekf_ready_s=4.0, home_lat=45.5232, home_lon=9.0410, home_offset=(-30.0, -20.0),
                 battery_drain_pct_s=0.05, refuse_first_commands=0):  # fmt: skip
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.url = f"udpout:127.0.0.1:{self.port}"
        self.mav = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        self.peer = None
        self.t = 0.0
        self.ekf_ready_s = ekf_ready_s
        self.lat0, self.lon0 = home_lat, home_lon
        self.pos = np.array([home_offset[0], home_offset[1], 0.0])  # ENU about (lat0, lon0), m
        self.home = self.pos.copy()
        self.vel = np.zeros(3)
        self.mode = 0
        self.armed = False
        self.t_armed = None
        self.target = None
        self.speed = 5.0
        self.rtl_stage = None
        self.streams: dict[int, float] = {}
        self.next_due: dict[int, float] = {}
        self.battery = 100.0
        self.drain = battery_drain_pct_s
        self.outages: list[tuple[float, float]] = []
        self.received: list = []
        self.sent_types: dict[str, int] = {}
        self.refuse = refuse_first_commands  # drop the first N COMMAND_LONGs silently (tests retries)
        self.hb_next = 0.0
        self.statustexts: list[str] = []
        self.mode_log: list[tuple[float, int]] = []
        self.ever_disarmed_early = False

    # geodesy: ENU about (lat0, lon0) on WGS-84, as the onboard side does it
    def latlon(self, e, n):
        lat, lon, _ = pymap3d.enu2geodetic(e, n, 0.0, self.lat0, self.lon0, 0.0)
        return float(lat), float(lon)

    def enu(self, lat, lon):
        e, n, _ = pymap3d.geodetic2enu(lat, lon, 0.0, self.lat0, self.lon0, 0.0)
        return float(e), float(n)

    def link_up(self) -> bool:
        return not any(a <= self.t < b for a, b in self.outages)

    # --- I/O ---------------------------------------------------------------------------------------------------
    def send(self, msg):
        self.sent_types[msg.get_type()] = self.sent_types.get(msg.get_type(), 0) + 1
        if self.peer is None or not self.link_up():
            return
        self.sock.sendto(msg.pack(self.mav), self.peer)

    def drain_input(self):
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except BlockingIOError:
                return
            if not self.link_up():
                continue
            self.peer = addr
            for m in self.mav.parse_buffer(data) or []:
                self.received.append((self.t, m))
                self.handle(m)

    def gcs_send(self, msg, sysid=255, compid=190):
        """Route a ground station's message to onboard, as the router does (packed with the GCS's ids)."""
        if self.peer is not None:
            gcs = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
            self.sock.sendto(msg.pack(gcs), self.peer)

    def pause_continue(self, continue_: int, sysid=255, compid=190, target_component=191):
        """MAV_CMD_DO_PAUSE_CONTINUE from a ground station to the onboard computer (1/191; 0: every component)."""
        self.gcs_send(mav.MAVLink_command_long_message(1, target_component, mav.MAV_CMD_DO_PAUSE_CONTINUE, 0,
                                                       continue_, 0, 0, 0, 0, 0, 0), sysid, compid)  # fmt: skip

    def reposition(self, e, n, alt):
        """A ground station's "fly here" (DO_REPOSITION with the change-mode flag) as ArduCopter applies it."""
        self.set_mode(GUIDED)
        self.target = np.array([e, n, alt])

    def text(self, severity, text):
        self.send(mav.MAVLink_statustext_message(severity, text.encode()))

    def from_onboard(self, mtype):
        """Messages of ``mtype`` onboard sent on its link."""
        return [(t, m) for t, m in self.received if m.get_type() == mtype]

    def ack(self, cmd, result):
        self.send(mav.MAVLink_command_ack_message(cmd, result))

    def ready(self):
        return self.t >= self.ekf_ready_s

    def handle(self, m):
        t = m.get_type()
        if t == "COMMAND_LONG":
            if self.refuse > 0 and m.command != mav.MAV_CMD_SET_MESSAGE_INTERVAL:
                self.refuse -= 1
                return
            c = m.command
            if c == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
                self.streams[int(m.param1)] = m.param2 / 1e6
                self.ack(c, 0)
            elif c == mav.MAV_CMD_DO_SET_MODE:
                self.set_mode(int(m.param2))
                self.ack(c, 0)
            elif c == mav.MAV_CMD_COMPONENT_ARM_DISARM:
                if m.param1 == 1:
                    if not self.ready():
                        self.send(mav.MAVLink_statustext_message(3, b"PreArm: Need Position Estimate"))
                        self.ack(c, mav.MAV_RESULT_FAILED)
                    elif self.mode != GUIDED:
                        self.ack(c, mav.MAV_RESULT_DENIED)
                    else:
                        self.armed, self.t_armed = True, self.t
                        self.ack(c, 0)
                else:
                    self.armed = False
                    self.ack(c, 0)
            elif c == mav.MAV_CMD_NAV_TAKEOFF:
                if self.armed and self.mode == GUIDED:
                    self.target = np.array([self.pos[0], self.pos[1], m.param7])
                    self.ack(c, 0)
                else:
                    self.ack(c, mav.MAV_RESULT_DENIED)
            elif c == mav.MAV_CMD_DO_CHANGE_SPEED:
                self.speed = min(m.param2, 10.0)
                self.ack(c, 0)
            else:
                self.ack(c, mav.MAV_RESULT_UNSUPPORTED)
        elif t == "REQUEST_DATA_STREAM":
            if m.req_stream_id == mav.MAV_DATA_STREAM_POSITION:
                self.streams[33] = 1.0 / max(m.req_message_rate, 1)
        elif t == "SET_POSITION_TARGET_GLOBAL_INT":
            if self.mode == GUIDED and self.armed and self.pos[2] > 1.0:
                e, n = self.enu(m.lat_int * 1e-7, m.lon_int * 1e-7)
                self.target = np.array([e, n, m.alt])

    def set_mode(self, mode):
        if mode != self.mode:
            self.mode_log.append((self.t, mode))
        self.mode = mode
        if mode == RTL:
            self.rtl_stage = "climb"
        elif mode == LAND:
            self.rtl_stage = None  # lands where it is, then disarms

    # --- physics and streams -------------------------------------------------------------------------------------
    def advance(self, dt_total, dt=0.05):
        n = max(1, int(round(dt_total / dt)))
        for _ in range(n):
            self.t = round(self.t + dt, 9)
            self._physics(dt)
            self._streams()

    def _physics(self, dt):
        self.battery = max(0.0, self.battery - self.drain * dt * (2.0 if self.armed else 0.1))
        if self.armed and self.t_armed is not None and self.pos[2] < 0.5 and self.target is None:
            if self.t - self.t_armed > 10.0:
                self.armed = False
                self.ever_disarmed_early = True
                self.send(mav.MAVLink_statustext_message(4, b"Disarming: takeoff timeout"))
        if not self.armed:
            self.vel[:] = 0
            return
        tgt = None
        if self.mode == GUIDED:
            tgt = self.target
        elif self.mode == RTL:
            if self.rtl_stage == "climb":
                tgt = np.array([self.pos[0], self.pos[1], max(self.pos[2], 15.0)])
                if abs(self.pos[2] - tgt[2]) < 0.2:
                    self.rtl_stage = "return"
            if self.rtl_stage == "return":
                tgt = np.array([self.home[0], self.home[1], self.pos[2]])
                if np.hypot(*(self.pos[:2] - self.home[:2])) < 0.3:
                    self.rtl_stage = "land"
            if self.rtl_stage == "land":
                tgt = np.array([self.home[0], self.home[1], 0.0])
        elif self.mode == LAND:
            tgt = np.array([self.pos[0], self.pos[1], 0.0])
        if tgt is None:
            self.vel[:] = 0
            return
        d = tgt - self.pos
        h = np.hypot(d[0], d[1])
        vh = min(self.speed, h / dt) if h > 0 else 0.0
        vz = float(np.clip(d[2] / dt, -1.5, 2.5))
        self.vel = np.array([d[0] / h * vh if h > 0 else 0.0, d[1] / h * vh if h > 0 else 0.0, vz])
        self.pos = self.pos + self.vel * dt
        if self.pos[2] <= 0.0 and self.mode in (RTL, LAND) and self.rtl_stage in ("land", None):
            self.pos[2] = 0.0
            self.armed = False
            self.target = None

    def _streams(self):
        tb = int(round(self.t * 1000))
        if self.t >= self.hb_next - 1e-9:
            self.hb_next += 1.0
            base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
            self.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                                    self.mode, 4 if self.armed else 3, 3))  # fmt: skip
        for mid, period in self.streams.items():
            if period <= 0:
                continue
            due = self.next_due.get(mid, self.t)
            if self.t + 1e-9 < due:
                continue
            self.next_due[mid] = due + period
            if mid == 33:
                if not self.ready():
                    continue
                lat, lon = self.latlon(self.pos[0], self.pos[1])
                self.send(mav.MAVLink_global_position_int_message(
                    tb, int(lat * 1e7), int(lon * 1e7), int((170 + self.pos[2]) * 1000), int(self.pos[2] * 1000),
                    int(self.vel[1] * 100), int(self.vel[0] * 100), int(-self.vel[2] * 100), 0))  # fmt: skip
            elif mid == 24:
                lat, lon = self.latlon(self.pos[0], self.pos[1])
                self.send(mav.MAVLink_gps_raw_int_message(tb * 1000, 3 if self.ready() else 1, int(lat * 1e7),
                                                          int(lon * 1e7), 170000, 80, 100, 0, 0, 12))  # fmt: skip
            elif mid == 1:
                self.send(mav.MAVLink_sys_status_message(0, 0, 0, 500, int(15800 - 20 * (100 - self.battery)),
                                                         -1, int(self.battery), 0, 0, 0, 0, 0, 0))  # fmt: skip
            elif mid == 2:
                self.send(mav.MAVLink_system_time_message(0, tb))

    def close(self):
        self.sock.close()


@dataclass(frozen=True)
class Measurement:
    """The receiver contract's measurement (docs/architecture.md)."""

    capture_time: float
    sample_index: int
    antenna: int
    subband: int
    ue_id: str
    eta: float
    gamma_db: float
    epsilon: float
    snr_db: float
    metric: float = 0.9  # M[n0] of the occasion's window (synthetic: above M_th)


class LockstepSdr:
    """pyadi-iio-like SDR whose rx() advances the scripted copter by one capture interval (lockstep)."""

    def __init__(self, copter: ScriptedCopter, interval_s=1.0, n=3840, fs=3.84e6, lose_every=0):
        self.copter, self.interval, self.n, self.fs = copter, interval_s, n, fs
        self.sample_rate, self.rx_lo, self.rx_rf_bandwidth = fs, 866e6, fs
        self.gain_control_mode_chan0 = self.gain_control_mode_chan1 = "manual"
        self.rx_hardwaregain_chan0 = self.rx_hardwaregain_chan1 = 50.0
        self.rx_enabled_channels, self.rx_buffer_size = [0, 1], n
        self.calls = 0
        self.lose_every = lose_every
        self.truth: list[tuple[float, np.ndarray]] = []  # (capture start, position) per buffer
        self.rng = np.random.default_rng(7)

    def rx(self):
        self.calls += 1
        self.copter.drain_input()  # commands that arrived are applied before the world moves
        self.copter.advance(self.interval)
        self.truth.append((self.copter.t - self.n / self.fs, self.copter.pos.copy()))
        if self.lose_every and self.calls % self.lose_every == 0:
            raise TimeoutError("buffer overflow (injected)")
        z = (self.rng.integers(-8, 8, self.n) + 1j * self.rng.integers(-8, 8, self.n)).astype(np.complex64)
        return [z, z.copy()]


class SyntheticReceiver:
    """Stands in for SrsReceiver: log-distance γ (dB) with shadowing from the copter's true position.

    ``occasions`` SRS occasions per buffer, two antennas with independent fading; a UE further than
    ``max_range_m`` or listed in ``silent`` is not detected.
    """

    def __init__(self, sdr: LockstepSdr, ues: dict[str, tuple[float, float, float]], p0=-10.0, n_exp=2.2,
                 sigma_db=2.0, occasions=4, silent=(), max_range_m=400.0, seed=3):  # fmt: skip
        self.sdr, self.ues, self.p0, self.n_exp, self.sigma = sdr, ues, p0, n_exp, sigma_db
        self.occasions, self.silent, self.max_range = occasions, set(silent), max_range_m
        self.rng = np.random.default_rng(seed)
        self.calls = 0
        self._events: list[dict] = []

    def pop_events(self):
        out, self._events = self._events, []
        return out

    def process(self, buffers, capture_time):
        self.calls += 1
        self._events.append({"kind": "acquired", "capture_time": capture_time, "antenna": 0, "subband": 0,
                             "sample_index": 0, "metric": float("nan")})  # fmt: skip
        _, pos = self.sdr.truth[-1]
        out = []
        for q in range(self.occasions):
            idx = int(q * len(buffers[0]) / self.occasions)
            for uid, (e, n, u) in self.ues.items():
                if uid in self.silent:
                    continue
                d = math.sqrt((pos[0] - e) ** 2 + (pos[1] - n) ** 2 + (pos[2] - u) ** 2)
                if d > self.max_range:
                    continue
                for ant in (0, 1):
                    g = self.p0 - 10 * self.n_exp * math.log10(d) + self.rng.normal(0, self.sigma)
                    out.append(Measurement(capture_time, idx + ant, ant, 0, uid, 0.0, g, 0.0, 10.0))
        return out


SIX_UES = {
    "UE1": (-25.0, 18.0, 1.0), "UE2": (22.0, 24.0, 1.0), "UE3": (5.0, -22.0, 1.0),
    "UE4": (-18.0, -14.0, 1.0), "UE5": (30.0, -5.0, 1.0), "UE6": (-40.0, 30.0, 1.0),
}  # fmt: skip


def mission_dict(ues=SIX_UES, **over):
    d = {
        "name": "scripted",
        "area": {"centre": [45.5232, 9.0410], "extent_m": [100.0, 80.0]},
        "flight": {"altitude_m": 25.0, "speed_m_s": 5.0},
        "radio": {"buffer_size": 3840, "log_iq": False},
        "refine": {"radius_m": 10.0},
        "ue": [{"id": u, "srs": {"c_srs": 1, "b_srs": 1, "n_rrc": i % 2, "n_cs": 3 * (i // 2)}}
               for i, u in enumerate(ues)],
    }  # fmt: skip
    for k, v in over.items():
        if isinstance(v, dict):
            d.setdefault(k, {}).update(v)
        else:
            d[k] = v
    return d


def test_peer_streams_only_when_asked_and_refuses_early_arming():
    c = ScriptedCopter(ekf_ready_s=2.0)
    cli = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    cli.settimeout(0.5)
    m = mav.MAVLink(None, srcSystem=1, srcComponent=191)
    try:
        cli.sendto(mav.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3).pack(m), ("127.0.0.1", c.port))
        c.drain_input()
        c.advance(1.0)
        assert set(c.sent_types) == {"HEARTBEAT"}
        cli.sendto(mav.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(m), ("127.0.0.1", c.port))
        c.drain_input()
        assert c.armed is False and "STATUSTEXT" in c.sent_types
    finally:
        c.close()
        cli.close()
