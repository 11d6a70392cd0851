"""ArduCopter-like autopilot flying the JSBSim F450 at 400 Hz.

Cascade as ArduCopter's (AC_PosControl → AC_AttitudeControl → AP_MotorsMatrix):

* 50 Hz: position (sqrt controller with WPNAV_ACCEL, speed limits WPNAV_SPEED / _UP / _DN) → velocity PI →
  acceleration → lean angles (ANGLE_MAX) and collective thrust (MOT_THST_HOVER, learnt by the vertical
  velocity integrator).  Modes, mission, land detector, arming and failsafes are evaluated here too.
* 400 Hz: angle P (ATC_ANG_*_P) → body-rate PID (ATC_RAT_*) → quad-X mixer in thrust space, linearised
  (thrust ∝ duty²) and compensated for battery voltage, roll/pitch before yaw.

Modes carry ArduCopter's ``custom_mode`` numbers (:data:`MODES`).  The paper's UAV (Sec. VI-A) flies its
mission with a companion computer in GUIDED (take-off, position targets, RTL) and AUTO; the paper's speed is
at most 6 m/s (Sec. V-A), so WPNAV_SPEED defaults to 5 m/s.

Everything here runs on simulation time only: same inputs, same seed → same trajectory to the bit.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from .flight_model import FT, FlightModel
from .sensors import Sensors

G = 9.80665
TWO_PI = 2.0 * math.pi

MODES: dict[str, int] = {
    "STABILIZE": 0, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9, "BRAKE": 17,
}
MODE_NAMES = {v: k for k, v in MODES.items()}
ARMABLE = {"STABILIZE", "ALT_HOLD", "GUIDED", "LOITER", "AUTO"}

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
# MAV_SEVERITY
SEV_CRITICAL, SEV_ERROR, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 3, 4, 5, 6


@dataclass(frozen=True)
class ParamSpec:
    default: float
    lo: float
    hi: float
    integer: bool = False
    doc: str = ""


# The parameters the autopilot really uses (ArduCopter names and units).
PARAM_SPECS: dict[str, ParamSpec] = {
    "SYSID_THISMAV": ParamSpec(1, 1, 255, True, "our system id"),
    "SYSID_MYGCS": ParamSpec(255, 1, 255, True, "GCS system id whose heartbeat feeds the GCS failsafe"),
    "ARMING_CHECK": ParamSpec(1, 0, 0x7FFFF, True, "1: all pre-arm checks; 0: none"),
    "DISARM_DELAY": ParamSpec(10, 0, 127, True, "s on the ground armed without take-off before auto-disarm"),
    "ANGLE_MAX": ParamSpec(3000, 1000, 8000, False, "cdeg maximum lean angle"),
    "WPNAV_SPEED": ParamSpec(500, 20, 2000, False, "cm/s horizontal speed in AUTO/GUIDED"),
    "WPNAV_SPEED_UP": ParamSpec(250, 10, 1000, False, "cm/s climb speed"),
    "WPNAV_SPEED_DN": ParamSpec(150, 10, 500, False, "cm/s descent speed"),
    "WPNAV_ACCEL": ParamSpec(250, 50, 500, False, "cm/s/s horizontal acceleration"),
    "WPNAV_RADIUS": ParamSpec(200, 5, 1000, False, "cm waypoint radius"),
    "WP_YAW_BEHAVIOR": ParamSpec(2, 0, 3, True, "0 never change yaw, 1/2 face the next waypoint, 3 not in RTL"),
    "RTL_ALT": ParamSpec(1500, 200, 300000, False, "cm RTL altitude above home"),
    "RTL_ALT_FINAL": ParamSpec(0, 0, 1000, False, "cm final altitude (0: land)"),
    "RTL_SPEED": ParamSpec(0, 0, 2000, False, "cm/s RTL speed (0: WPNAV_SPEED)"),
    "RTL_LOIT_TIME": ParamSpec(2000, 0, 60000, False, "ms hover above home before descending"),
    "LAND_SPEED": ParamSpec(50, 30, 200, False, "cm/s final descent speed"),
    "LAND_SPEED_HIGH": ParamSpec(0, 0, 500, False, "cm/s descent above 10 m (0: WPNAV_SPEED_DN)"),
    "PILOT_TKOFF_ALT": ParamSpec(0, 0, 1000, False, "cm (unused without RC)"),
    "ATC_ANG_RLL_P": ParamSpec(4.5, 0.5, 12, False, ""),
    "ATC_ANG_PIT_P": ParamSpec(4.5, 0.5, 12, False, ""),
    "ATC_ANG_YAW_P": ParamSpec(4.5, 0.5, 12, False, ""),
    "ATC_RAT_RLL_P": ParamSpec(0.10, 0.0, 0.5, False, ""),
    "ATC_RAT_RLL_I": ParamSpec(0.10, 0.0, 2.0, False, ""),
    "ATC_RAT_RLL_D": ParamSpec(0.0025, 0.0, 0.05, False, ""),
    "ATC_RAT_PIT_P": ParamSpec(0.10, 0.0, 0.5, False, ""),
    "ATC_RAT_PIT_I": ParamSpec(0.10, 0.0, 2.0, False, ""),
    "ATC_RAT_PIT_D": ParamSpec(0.0025, 0.0, 0.05, False, ""),
    "ATC_RAT_YAW_P": ParamSpec(0.30, 0.0, 2.0, False, ""),
    "ATC_RAT_YAW_I": ParamSpec(0.03, 0.0, 1.0, False, ""),
    "PSC_POSXY_P": ParamSpec(1.0, 0.1, 5.0, False, ""),
    "PSC_VELXY_P": ParamSpec(2.0, 0.1, 6.0, False, ""),
    "PSC_VELXY_I": ParamSpec(1.0, 0.0, 5.0, False, ""),
    "PSC_POSZ_P": ParamSpec(1.0, 0.1, 5.0, False, ""),
    "PSC_VELZ_P": ParamSpec(4.0, 0.1, 10.0, False, ""),
    "PSC_VELZ_I": ParamSpec(0.5, 0.0, 5.0, False, "thrust fraction per m/s·s"),
    "MOT_THST_HOVER": ParamSpec(0.5, 0.125, 0.6875, False, "hover duty"),
    "MOT_SPIN_ARM": ParamSpec(0.10, 0.0, 0.2, False, "duty when armed and idle"),
    "MOT_SPIN_MIN": ParamSpec(0.15, 0.0, 0.3, False, "minimum duty in flight"),
    "BATT_CAPACITY": ParamSpec(5000, 0, 100000, True, "mAh"),
    "BATT_ARM_VOLT": ParamSpec(14.2, 0, 100, False, "V minimum to arm"),
    "BATT_LOW_VOLT": ParamSpec(14.0, 0, 100, False, "V low-battery failsafe (filtered)"),
    "BATT_CRT_VOLT": ParamSpec(13.4, 0, 100, False, "V critical-battery failsafe"),
    "BATT_LOW_MAH": ParamSpec(0, 0, 100000, False, "mAh remaining for low failsafe (0: off)"),
    "BATT_CRT_MAH": ParamSpec(0, 0, 100000, False, "mAh remaining for critical failsafe (0: off)"),
    "BATT_LOW_TIMER": ParamSpec(10, 0, 120, True, "s below the threshold before the failsafe"),
    "BATT_FS_LOW_ACT": ParamSpec(2, 0, 5, True, "0 none, 1 land, 2 RTL"),
    "BATT_FS_CRT_ACT": ParamSpec(1, 0, 5, True, "0 none, 1 land, 2 RTL"),
    "FS_GCS_ENABLE": ParamSpec(1, 0, 7, True, "0 off, 1 RTL, 5 land"),
    "FS_GCS_TIMEOUT": ParamSpec(5, 2, 120, False, "s without GCS heartbeat"),
}
# fixed facts of this vehicle that ground stations read (ArduCopter names); only their own value is accepted
PARAM_SPECS.update({
    "FORMAT_VERSION": ParamSpec(120, 120, 120, True, "parameter storage format (ArduCopter)"),
    "FRAME_CLASS": ParamSpec(1, 1, 1, True, "1: quad"),
    "FRAME_TYPE": ParamSpec(1, 1, 1, True, "1: X"),
    "BATT_MONITOR": ParamSpec(4, 4, 4, True, "4: analog voltage and current"),
    "GPS_TYPE": ParamSpec(2, 2, 2, True, "2: u-blox"),
})
for _g in ("RAW_SENS", "EXT_STAT", "RC_CHAN", "RAW_CTRL", "POSITION", "EXTRA1", "EXTRA2", "EXTRA3", "PARAMS",
           "ADSB"):
    PARAM_SPECS[f"MAV1_{_g}"] = ParamSpec(0, 0, 50, True, "Hz stream rate for the group on every link")
from . import pilot_input, sim_params  # noqa: E402,F401  h-simfx: they add SIM_* and pilot-input specs


class Params:
    """Named parameters with ranges; ``set`` refuses unknown names and out-of-range values."""

    def __init__(self, overrides: dict | None = None):
        self.values = {k: float(s.default) for k, s in PARAM_SPECS.items()}
        self.names = list(PARAM_SPECS)
        self.listeners = []
        for k, v in (overrides or {}).items():
            ok, why = self.set(k, v)
            if not ok:
                raise ValueError(f"params.{k}: {why}")

    @staticmethod
    def canonical(name: str) -> str:
        if name.startswith("SR0_"):
            return "MAV1_" + name[4:]
        return name

    def __getitem__(self, name: str) -> float:
        return self.values[self.canonical(name)]

    def set(self, name: str, value: float) -> tuple[bool, str]:
        name = self.canonical(name)
        spec = PARAM_SPECS.get(name)
        if spec is None:
            return False, "unknown parameter"
        v = float(value)
        if not math.isfinite(v) or not spec.lo <= v <= spec.hi:
            return False, f"{v} out of range {spec.lo}..{spec.hi}"
        if spec.integer:
            v = float(round(v))
        self.values[name] = v
        for fn in self.listeners:
            fn(name, v)
        return True, ""


def _sqrt_ctrl(err: float, p: float, accel: float) -> float:
    """ArduPilot's sqrt controller: linear near zero, constant deceleration further out."""
    lin = accel / (p * p)
    if err > lin:
        return math.sqrt(2.0 * accel * (err - lin / 2.0))
    if err < -lin:
        return -math.sqrt(2.0 * accel * (-err - lin / 2.0))
    return p * err


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % TWO_PI - math.pi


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


class Autopilot:
    """Modes, mission, failsafes and the control cascade over a :class:`FlightModel` and :class:`Sensors`."""

    def __init__(self, fm: FlightModel, sensors: Sensors, params: Params):
        self.fm = fm
        self.sensors = sensors
        self.params = params
        self.events: deque = deque()  # ("statustext", sev, text) | ("mission_reached", seq) | ("mode", name)
        self.history: deque = deque(maxlen=200)  # (t, kind, value): recent texts, modes, reached items
        g = fm.getter
        self._p, self._q, self._r = g("velocities/p-rad_sec"), g("velocities/q-rad_sec"), g("velocities/r-rad_sec")
        self._phi, self._theta, self._psi = g("attitude/phi-rad"), g("attitude/theta-rad"), g("attitude/psi-rad")
        self._lat, self._lon, self._alt = g("position/lat-geod-rad"), g("position/long-gc-rad"), \
            g("position/h-sl-meters")
        self._vn, self._ve, self._vd = g("velocities/v-north-fps"), g("velocities/v-east-fps"), \
            g("velocities/v-down-fps")
        self.dt = fm.dt
        self.n = 0
        self.t = 0.0
        self.armed = False
        self.mode = "STABILIZE"
        self.landed = True
        self.home = fm.home
        self.home_set = False
        self.motors = (0.0, 0.0, 0.0, 0.0)
        # estimate (NED about home), refreshed at 50 Hz
        self.pos = [0.0, 0.0, 0.0]
        self.vel = [0.0, 0.0, 0.0]
        self.ekf_ok = False
        # targets
        self.tgt_pos = None  # [n, e, d] or None
        self.tgt_vel = None  # [vn, ve, vd] velocity command (GUIDED velocity control)
        self.tgt_vel_t = 0.0
        self.tgt_yaw = 0.0
        self.yaw_rate_cmd = None
        self.speed_xy = 5.0
        self.v_des = [0.0, 0.0, 0.0]
        self.roll_d = self.pitch_d = 0.0
        self.thrust = 0.0
        self.iv = [0.0, 0.0]
        self.iz = 0.0
        self.ir = [0.0, 0.0, 0.0]
        self.dlp = [0.0, 0.0]
        self.prev_rate = [0.0, 0.0]
        self.v_ratio = 1.0
        self.takeoff_alt = None
        self.phase = ""
        self.phase_t = 0.0
        self.land_t = 0.0
        self.maybe_T = None
        self.armed_idle_t = 0.0
        self.mission: list[MissionItem] = []
        self.mission_seq = 0
        self.mission_hold_until = None
        self.mission_reached_sent = -1
        self.last_gcs_hb = None
        self.fs_gcs = self.fs_batt_low = self.fs_batt_crit = False
        self.batt_low_since = self.batt_crit_since = None
        self.batt_filt = fm.battery.voltage
        self.params.listeners.append(self._on_param)
        self._load_gains()
        self.boot_text_sent = False
        self.pilot = pilot_input.PilotInput(params)  # h-simfx: RC receiver, overrides, LOITER/ALT_HOLD sticks

    # ------------------------------------------------------------------ parameters and messages
    def _on_param(self, name, value):
        self._load_gains()

    def _load_gains(self):
        p = self.params
        self.k_ang = (p["ATC_ANG_RLL_P"], p["ATC_ANG_PIT_P"], p["ATC_ANG_YAW_P"])
        self.k_rate_p = (p["ATC_RAT_RLL_P"], p["ATC_RAT_PIT_P"], p["ATC_RAT_YAW_P"])
        self.k_rate_i = (p["ATC_RAT_RLL_I"], p["ATC_RAT_PIT_I"], p["ATC_RAT_YAW_I"])
        self.k_rate_d = (p["ATC_RAT_RLL_D"], p["ATC_RAT_PIT_D"])
        self.angle_max = math.radians(p["ANGLE_MAX"] / 100.0)
        self.hover_T = p["MOT_THST_HOVER"] ** 2
        self.spin_arm = p["MOT_SPIN_ARM"]
        self.spin_min_T = p["MOT_SPIN_MIN"] ** 2
        self.wp_speed = p["WPNAV_SPEED"] / 100.0
        self.speed_up = p["WPNAV_SPEED_UP"] / 100.0
        self.speed_dn = p["WPNAV_SPEED_DN"] / 100.0
        self.accel_xy = p["WPNAV_ACCEL"] / 100.0

    def text(self, severity: int, msg: str):
        self.events.append(("statustext", severity, msg))
        self.history.append((round(self.t, 4), "statustext", msg))

    def set_gcs_heartbeat(self):
        self.last_gcs_hb = self.t

    # ------------------------------------------------------------------ geometry
    def rel_alt(self) -> float:
        return -self.pos[2]

    def ned_of(self, lat_deg: float, lon_deg: float, alt_rel: float) -> list[float]:
        n, e, _ = self.fm.local_ned(math.radians(lat_deg), math.radians(lon_deg), 0.0)
        return [n, e, -alt_rel]

    def global_of(self, n: float, e: float, d: float) -> tuple[float, float, float]:
        fm = self.fm
        lat0, lon0, alt0 = self.home
        lat = lat0 + math.degrees(n / fm._k_north)
        scale = fm._k_east * math.cos(math.radians(0.5 * (lat + lat0))) / fm._cos0
        return (lat, lon0 + math.degrees(e / scale), alt0 - d)

    def item_target(self, it: MissionItem) -> list[float]:
        """NED target of a mission item; lat/lon 0 means 'here', alt 0 on a waypoint means 'current'."""
        if it.x == 0 and it.y == 0:
            n, e = self.pos[0], self.pos[1]
        else:
            n, e, _ = self.ned_of(it.x / 1e7, it.y / 1e7, 0.0)
        alt = it.z - self.home[2] if it.frame in FRAMES_ABSOLUTE else it.z
        return [n, e, -alt]

    # ------------------------------------------------------------------ commands (return MAV_RESULT, text)
    def prearm_failure(self) -> str | None:
        if self.params["ARMING_CHECK"] == 0:
            return None
        fix = self.sensors.last_fix
        if fix is None or fix.fix_type < 3:
            return "PreArm: GPS 1: Bad fix"
        if not self.ekf_ok:
            return "PreArm: Need Position Estimate"
        if fix.hdop > 2.0:
            return "PreArm: GPS 1: High GPS HDOP"
        if self.fm.battery.voltage < self.params["BATT_ARM_VOLT"]:
            return "PreArm: Battery 1 below minimum arming voltage"
        if self.fs_batt_low or self.fs_batt_crit:
            return "PreArm: Battery failsafe"
        return None

    def arm(self, force: bool = False) -> tuple[int, str | None]:
        if self.armed:
            return ACCEPTED, None
        if self.mode not in ARMABLE:
            return FAILED, "Arm: Mode not armable"
        if not force:
            why = self.prearm_failure()
            if why:
                return FAILED, why
        self.armed = True
        self.landed = True
        self.armed_idle_t = self.t
        self._reset_integrators()
        if not self.home_set:
            self._set_home_here()
        self.tgt_pos = list(self.pos)
        self.tgt_yaw = self._psi()
        self.takeoff_alt = None
        self.text(SEV_INFO, "Arming motors")
        return ACCEPTED, None

    def disarm(self, force: bool = False, reason: str = "") -> tuple[int, str | None]:
        if not self.armed:
            return ACCEPTED, None
        if not self.landed and not force:
            return DENIED, "Disarm: not landed"
        self.armed = False
        self.takeoff_alt = None
        self.text(SEV_INFO, "Disarming motors" + (f" ({reason})" if reason else ""))
        return ACCEPTED, None

    def set_mode(self, name: str, reason: str = "") -> tuple[int, str | None]:
        if name not in MODES:
            return UNSUPPORTED, None
        needs_pos = name in ("GUIDED", "AUTO", "LOITER", "RTL", "BRAKE")
        if needs_pos and not self.ekf_ok and self.params["ARMING_CHECK"] != 0:
            return FAILED, f"Mode change to {name} failed: requires position"
        if name == "AUTO" and self.armed and not self.mission_nav_items():
            return FAILED, "Mode change to AUTO failed: no mission"
        prev = self.mode
        self.mode = name
        self.phase, self.phase_t = "", self.t
        self.yaw_rate_cmd = None
        self.tgt_vel = None
        if name in ("GUIDED", "LOITER", "BRAKE", "ALT_HOLD"):
            if not (name == "GUIDED" and prev == "GUIDED" and self.tgt_pos is not None):
                self.tgt_pos = list(self.pos)  # hold here (re-selecting GUIDED keeps its target)
            self.speed_xy = self.wp_speed
        elif name == "AUTO":
            self.mission_seq = max(1, self.mission_seq) if self.mission_seq < len(self.mission) else 1
            self._start_item()
        elif name == "RTL":
            self.phase = "climb"
            self.speed_xy = self.params["RTL_SPEED"] / 100.0 or self.wp_speed
        elif name == "LAND":
            self.tgt_pos = [self.pos[0], self.pos[1], self.pos[2]]
        self.events.append(("mode", name))
        self.history.append((round(self.t, 4), "mode", name))
        if reason:
            self.text(SEV_WARNING, reason)
        return ACCEPTED, None

    def takeoff(self, alt_rel: float) -> tuple[int, str | None]:
        if not (0.0 < alt_rel <= 1000.0) or not math.isfinite(alt_rel):
            return DENIED, None
        if self.mode != "GUIDED" or not self.armed:
            return FAILED, None if self.armed else "Takeoff: not armed"
        if not self.landed:
            return FAILED, None
        self.takeoff_alt = alt_rel
        self.tgt_pos = [self.pos[0], self.pos[1], -alt_rel]
        self.speed_xy = self.wp_speed
        self.landed = False
        self._reset_integrators()
        return ACCEPTED, None

    def goto(self, n: float, e: float, d: float | None, yaw: float | None = None) -> tuple[int, str | None]:
        if self.mode != "GUIDED":
            return FAILED, None
        if not self.armed or (self.landed and self.takeoff_alt is None):
            return FAILED, None
        self.tgt_vel = None
        self.tgt_pos = [n, e, self.tgt_pos[2] if d is None and self.tgt_pos else (d if d is not None else
                                                                                   self.pos[2])]
        if yaw is not None and math.isfinite(yaw):
            self.tgt_yaw = yaw
            self.yaw_fixed = True
        else:
            self.yaw_fixed = False
        return ACCEPTED, None

    def set_velocity(self, vn: float, ve: float, vd: float, yaw_rate: float | None = None):
        if self.mode != "GUIDED" or not self.armed or self.landed:
            return FAILED, None
        lim = self.wp_speed
        s = math.hypot(vn, ve)
        if s > lim:
            vn, ve = vn * lim / s, ve * lim / s
        self.tgt_vel = [vn, ve, max(-self.speed_up, min(self.speed_dn, vd))]
        self.tgt_vel_t = self.t
        self.yaw_rate_cmd = yaw_rate
        return ACCEPTED, None

    def change_speed(self, speed: float) -> tuple[int, str | None]:
        if not (0.2 <= speed <= 20.0):
            return DENIED, None
        self.speed_xy = speed
        return ACCEPTED, None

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

    # ------------------------------------------------------------------ internals
    def _set_home_here(self):
        """Home is the take-off point (the flight model's origin); mark it set and announce HOME_POSITION."""
        self.home_set = True
        self.events.append(("home",))

    def _reset_integrators(self):
        self.iv = [0.0, 0.0]
        self.iz = 0.0
        self.ir = [0.0, 0.0, 0.0]
        self.v_des = [0.0, 0.0, 0.0]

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

    def _rtl_update(self) -> bool:
        """RTL state machine (also used by the NAV_RTL mission item); True when landed or at final alt."""
        rtl_alt = max(self.params["RTL_ALT"] / 100.0, 2.0)
        ph = self.phase if self.mode == "RTL" else getattr(self, "rtl_phase", "climb")

        def setp(p):
            if self.mode == "RTL":
                self.phase = p
            else:
                self.rtl_phase = p
            self.phase_t = self.t

        if ph in ("", "climb"):
            self.tgt_pos = [self.pos[0], self.pos[1], -max(rtl_alt, self.rel_alt())]
            if self.rel_alt() >= rtl_alt - 0.5 or self.rel_alt() >= -self.tgt_pos[2] - 0.5:
                setp("return")
        elif ph == "return":
            self.tgt_pos = [0.0, 0.0, self.tgt_pos[2]]
            if self._reached(self.tgt_pos, 1.0):
                setp("loiter")
        elif ph == "loiter":
            if self.t - self.phase_t >= self.params["RTL_LOIT_TIME"] / 1000.0:
                setp("final")
        elif ph == "final":
            final = self.params["RTL_ALT_FINAL"] / 100.0
            if final > 0:
                self.tgt_pos = [0.0, 0.0, -final]
                return self._reached(self.tgt_pos, 1.0)
            self._land_descent()
            return self.landed
        return False

    def _land_descent(self):
        """Descend at LAND_SPEED_HIGH above 10 m, LAND_SPEED below; horizontal position held."""
        high = self.params["LAND_SPEED_HIGH"] / 100.0 or self.speed_dn
        rate = high if self.rel_alt() > 10.0 else self.params["LAND_SPEED"] / 100.0
        self.land_rate = rate

    def _update_estimate(self):
        fm = self.fm
        n, e, d = fm.local_ned(self._lat(), self._lon(), self._alt())
        err = self.sensors.nav_error
        self.pos[0], self.pos[1], self.pos[2] = n + err[0], e + err[1], d + err[2]
        self.vel[0], self.vel[1], self.vel[2] = self._vn() * FT, self._ve() * FT, self._vd() * FT

    def _land_detector(self):
        """ArduCopter-like: descending demanded, thrust low, vertical speed ~0 for 1 s → landed."""
        if self.landed:
            return
        descending = getattr(self, "land_rate", None) is not None
        if descending and abs(self.vel[2]) < 0.25 and self.thrust < 0.75 * self.hover_T:
            if self.land_t == 0.0:
                self.land_t = self.t
            elif self.t - self.land_t >= 1.0:
                self.landed = True
                self.land_rate = None
                self.text(SEV_INFO, "Landed")
                self.disarm(reason="landed")
                if self.mode == "AUTO" and self.mission_seq < len(self.mission):
                    self._item_done()
        else:
            self.land_t = 0.0

    def _failsafes(self):
        p = self.params.values
        b = self.fm.battery
        self.batt_filt += (b.voltage - self.batt_filt) * min(1.0, 0.02 / 1.0)
        remaining_mah = p["BATT_CAPACITY"] - b.consumed_mah
        low = (p["BATT_LOW_VOLT"] > 0 and self.batt_filt < p["BATT_LOW_VOLT"]) or \
            (p["BATT_LOW_MAH"] > 0 and remaining_mah < p["BATT_LOW_MAH"])
        crit = (p["BATT_CRT_VOLT"] > 0 and self.batt_filt < p["BATT_CRT_VOLT"]) or \
            (p["BATT_CRT_MAH"] > 0 and remaining_mah < p["BATT_CRT_MAH"])
        timer = p["BATT_LOW_TIMER"]
        self.batt_low_since = (self.batt_low_since if self.batt_low_since is not None else self.t) if low else None
        self.batt_crit_since = (self.batt_crit_since if self.batt_crit_since is not None else self.t) \
            if crit else None
        if crit and not self.fs_batt_crit and self.t - self.batt_crit_since >= timer:
            self.fs_batt_crit = True
            self.text(SEV_CRITICAL, f"Battery 1 is critical {self.batt_filt:.2f}V used {b.consumed_mah:.0f} mAh")
            self._fs_action(p["BATT_FS_CRT_ACT"], "Battery Failsafe")
        elif low and not self.fs_batt_low and self.t - self.batt_low_since >= timer:
            self.fs_batt_low = True
            self.text(SEV_CRITICAL, f"Battery 1 is low {self.batt_filt:.2f}V used {b.consumed_mah:.0f} mAh")
            self._fs_action(p["BATT_FS_LOW_ACT"], "Battery Failsafe")
        if p["FS_GCS_ENABLE"] and self.last_gcs_hb is not None and self.armed:
            lost = self.t - self.last_gcs_hb > p["FS_GCS_TIMEOUT"]
            if lost and not self.fs_gcs:
                self.fs_gcs = True
                self.text(SEV_CRITICAL, "GCS Failsafe")
                self._fs_action(5 if p["FS_GCS_ENABLE"] == 5 else 2, "GCS Failsafe")
            elif not lost and self.fs_gcs:
                self.fs_gcs = False
                self.text(SEV_CRITICAL, "GCS Failsafe Cleared")

    def _fs_action(self, action: float, why: str):
        if not self.armed:
            return
        if self.landed:
            self.disarm(reason=why)
            return
        if action in (2, 3, 4) and self.mode not in ("RTL", "LAND"):
            if self.ekf_ok:
                self.set_mode("RTL", f"{why}: RTL")
                return
        if action in (1, 2, 3, 4, 5) and self.mode != "LAND":
            self.set_mode("LAND", f"{why}: LAND")

    # ------------------------------------------------------------------ the 50 Hz outer loop
    def _outer(self):
        dt = 8 * self.dt
        pv = self.params.values
        self._update_estimate()
        sens = self.sensors
        if self.t >= sens.next_gnss_t:
            st = (self._lat(), self._lon(), self._alt())
            sens.update_gnss(self.t, math.degrees(st[0]), math.degrees(st[1]), st[2], self.vel, self.fm._k_north,
                             self.fm._k_east)
            if not self.ekf_ok and self.t >= sens.cfg.ekf_ready_s and sens.last_fix.fix_type >= 3:
                self.ekf_ok = True
                self.text(SEV_INFO, "EKF3 IMU0 is using GPS")
                if not self.home_set:
                    self._set_home_here()
            elif self.ekf_ok and not sens.nav_position_ok(self.t):  # h-simfx: no GNSS, dead reckoning over
                self.ekf_ok = False
                self.text(SEV_WARNING, "EKF3 IMU0 stopped aiding")
        self.v_ratio = max(0.3, self.fm.battery.voltage / 16.8)
        self._failsafes()
        if not self.armed:
            self.land_rate = None
            return
        if self.landed and self.mode in ("LOITER", "ALT_HOLD") and self.pilot.takeoff(self):  # h-simfx
            self.landed = False  # pilot take-off: throttle above the dead zone
            self.tgt_pos = list(self.pos)
            self._reset_integrators()
        if self.landed:
            if self.t - self.armed_idle_t >= pv["DISARM_DELAY"] > 0 and self.mode != "AUTO":
                self.disarm(reason="auto disarm")
            self._reset_integrators()
            return
        self.land_rate = None
        mode = self.mode
        # -- mode logic: sets tgt_pos / tgt_vel / land_rate
        if mode == "AUTO":
            self._mission_update()
        elif mode == "RTL":
            self._rtl_update()
        elif mode == "LAND":
            self._land_descent()
        elif mode == "GUIDED" and self.tgt_vel is not None and self.t - self.tgt_vel_t > 3.0:
            self.tgt_vel = [0.0, 0.0, 0.0]  # velocity commands time out like ArduCopter's guided (3 s)
        pil = self.pilot.demand(self, dt) if mode in ("LOITER", "ALT_HOLD") else None  # h-simfx: sticks
        if pil is not None:
            self.yaw_rate_cmd = pil.yaw_rate
            if pil.climb is not None and pil.climb < 0.0:  # pilot descent: the land detector may see touchdown
                self.land_rate = -pil.climb
        self._land_detector()
        if self.landed:
            return
        pos, vel = self.pos, self.vel
        # -- horizontal
        tv = self.tgt_vel
        if mode in ("STABILIZE", "ALT_HOLD"):
            vdx = vdy = None
        elif pil is not None and pil.vel_ne is not None:  # h-simfx: LOITER sticks → velocity
            vdx, vdy = pil.vel_ne
            self.tgt_pos = [pos[0], pos[1], self.tgt_pos[2]]
        elif tv is not None:
            vdx, vdy = tv[0], tv[1]
            self.tgt_pos = [pos[0], pos[1], self.tgt_pos[2] if self.tgt_pos else pos[2]]
        elif mode == "BRAKE" and self.phase != "hold":  # stop as hard as allowed, then hold where it stopped
            vdx = vdy = 0.0
            self.tgt_pos = [pos[0], pos[1], self.tgt_pos[2]]
            if vel[0] ** 2 + vel[1] ** 2 < 0.04:
                self.phase = "hold"
        else:
            tp = self.tgt_pos
            ex, ey = tp[0] - pos[0], tp[1] - pos[1]
            dist = math.hypot(ex, ey)
            kp = pv["PSC_POSXY_P"]
            lim = self.wp_speed if mode in ("LOITER", "BRAKE", "LAND") else self.speed_xy
            vs = min(lim, _sqrt_ctrl(dist, kp, self.accel_xy)) if dist > 1e-6 else 0.0
            vdx, vdy = (ex / dist * vs, ey / dist * vs) if dist > 1e-6 else (0.0, 0.0)
        yaw = self._psi()
        if vdx is None:
            ax = ay = 0.0
            self.iv = [0.0, 0.0]
        else:
            # acceleration-limited velocity demand (WPNAV_ACCEL); BRAKE stops harder
            amax = self.accel_xy * (2.0 if mode == "BRAKE" else 1.0) * dt
            dvx, dvy = vdx - self.v_des[0], vdy - self.v_des[1]
            dvn = math.hypot(dvx, dvy)
            shaping = dvn > amax  # demand still ramping: hold the integrator (anti wind-up)
            if shaping:
                dvx, dvy = dvx * amax / dvn, dvy * amax / dvn
            self.v_des[0] += dvx
            self.v_des[1] += dvy
            kv, ki = pv["PSC_VELXY_P"], pv["PSC_VELXY_I"]
            evx, evy = self.v_des[0] - vel[0], self.v_des[1] - vel[1]
            if not shaping:
                self.iv[0] = max(-2.0, min(2.0, self.iv[0] + ki * evx * dt))
                self.iv[1] = max(-2.0, min(2.0, self.iv[1] + ki * evy * dt))
            ax = kv * evx + self.iv[0] + dvx / dt  # acceleration feed-forward, as AC_PosControl
            ay = kv * evy + self.iv[1] + dvy / dt
            alim = G * math.tan(self.angle_max)
            an = math.hypot(ax, ay)
            if an > alim:
                ax, ay = ax * alim / an, ay * alim / an
            # yaw: face the next waypoint on long legs (WP_YAW_BEHAVIOR 1/2; 3: except in RTL)
            yaw_beh = pv["WP_YAW_BEHAVIOR"]
            if mode in ("AUTO", "RTL", "GUIDED") and yaw_beh and tv is None \
                    and not (yaw_beh == 3 and mode == "RTL") and not getattr(self, "yaw_fixed", False):
                tp = self.tgt_pos
                if math.hypot(tp[0] - pos[0], tp[1] - pos[1]) > 3.0:
                    self.tgt_yaw = math.atan2(tp[1] - pos[1], tp[0] - pos[0])
        cy, sy = math.cos(yaw), math.sin(yaw)
        a_fwd = ax * cy + ay * sy
        a_right = -ax * sy + ay * cy
        self.pitch_d = math.atan2(-a_fwd, G)
        self.roll_d = math.atan2(a_right * math.cos(self.pitch_d), G)
        if pil is not None and pil.lean is not None:  # h-simfx: ALT_HOLD sticks → lean angles
            self.roll_d, self.pitch_d = pil.lean
        if self.land_t:  # "land complete maybe": on the legs, level out and stop fighting the wind
            self.pitch_d = self.roll_d = 0.0
            self.iv = [0.0, 0.0]
        # -- vertical (NED down positive)
        if self.land_rate is not None:
            vzd = self.land_rate
            self.tgt_pos = [self.tgt_pos[0], self.tgt_pos[1], pos[2]] if self.tgt_pos else list(pos)
        elif pil is not None and pil.climb is not None:  # h-simfx: throttle stick → climb rate
            vzd = -pil.climb
            self.tgt_pos[2] = pos[2]
        elif tv is not None and mode == "GUIDED":
            vzd = tv[2]
        else:
            ez = self.tgt_pos[2] - pos[2]
            vzd = _sqrt_ctrl(ez, pv["PSC_POSZ_P"], 2.5)
            vzd = max(-self.speed_up, min(self.speed_dn, vzd))
        dvz = max(-2.5 * dt, min(2.5 * dt, vzd - self.v_des[2]))
        self.v_des[2] += dvz
        ez_v = vel[2] - self.v_des[2]
        self.iz = max(-0.2, min(0.2, self.iz + pv["PSC_VELZ_I"] * ez_v * dt * self.hover_T))
        az = pv["PSC_VELZ_P"] * (self.v_des[2] - vel[2])  # down-positive acceleration demand
        tilt = max(0.5, math.cos(self._phi()) * math.cos(self._theta()))
        T = (self.hover_T * (1.0 - az / G) + self.iz) / tilt
        if self.land_t:  # land complete maybe: throttle down to the minimum within 0.5 s, relax the rate loop
            self.maybe_T = max(self.spin_min_T, (self.maybe_T if self.maybe_T is not None else self.thrust)
                               - 2.0 * self.hover_T * dt)
            T = min(T, self.maybe_T)
            self.ir = [0.0, 0.0, 0.0]
        else:
            self.maybe_T = None
        self.thrust = max(self.spin_min_T, min(0.95, T))

    # ------------------------------------------------------------------ the 400 Hz step
    def step(self):
        """One 400 Hz step: outer loop every 8th step, attitude + rate control and mixer, then physics."""
        self.n += 1
        if self.n % 8 == 1:
            self._outer()
        if not self.armed:
            self.motors = (0.0, 0.0, 0.0, 0.0)
        elif self.landed:
            s = self.spin_arm
            self.motors = (s, s, s, s)
        else:
            self.motors = self._attitude_rate_mix()
        self.fm.step(self.motors)
        self.t = self.fm.t

    def _attitude_rate_mix(self):
        dt = self.dt
        phi, theta, psi = self._phi(), self._theta(), self._psi()
        gn = self.sensors.gyro_noise()
        p, q, r = self._p() + gn[0], self._q() + gn[1], self._r() + gn[2]
        lim = self.angle_max
        rd = self.roll_d
        rd = rd if -lim <= rd <= lim else (lim if rd > 0 else -lim)
        pd = self.pitch_d
        pd = pd if -lim <= pd <= lim else (lim if pd > 0 else -lim)
        ka = self.k_ang
        phid = ka[0] * (rd - phi)
        thetad = ka[1] * (pd - theta)
        if self.yaw_rate_cmd is not None:
            psid = self.yaw_rate_cmd
            self.tgt_yaw = psi
        else:
            psid = ka[2] * _wrap_pi(self.tgt_yaw - psi)
            psid = psid if -1.0 <= psid <= 1.0 else (1.0 if psid > 0 else -1.0)
        sphi, cphi = math.sin(phi), math.cos(phi)
        sth, cth = math.sin(theta), math.cos(theta)
        p_d = phid - sth * psid
        q_d = cphi * thetad + sphi * cth * psid
        r_d = -sphi * thetad + cphi * cth * psid
        kp, ki, kd = self.k_rate_p, self.k_rate_i, self.k_rate_d
        ir = self.ir
        ep, eq, er = p_d - p, q_d - q, r_d - r
        i0, i1, i2 = ir[0] + ki[0] * ep * dt, ir[1] + ki[1] * eq * dt, ir[2] + ki[2] * er * dt
        ir[0] = i0 if -0.2 <= i0 <= 0.2 else (0.2 if i0 > 0 else -0.2)
        ir[1] = i1 if -0.2 <= i1 <= 0.2 else (0.2 if i1 > 0 else -0.2)
        ir[2] = i2 if -0.2 <= i2 <= 0.2 else (0.2 if i2 > 0 else -0.2)
        # derivative on measurement, 20 Hz low-pass
        dl = self.dlp
        dl[0] += 0.27 * ((p - self.prev_rate[0]) / dt - dl[0])
        dl[1] += 0.27 * ((q - self.prev_rate[1]) / dt - dl[1])
        self.prev_rate[0], self.prev_rate[1] = p, q
        ur = kp[0] * ep + ir[0] - kd[0] * dl[0]
        up = kp[1] * eq + ir[1] - kd[1] * dl[1]
        uy = kp[2] * er + ir[2]
        uy = uy if -0.15 <= uy <= 0.15 else (0.15 if uy > 0 else -0.15)
        T = self.thrust
        # quad-X in thrust space, motor order 1 FR(CCW) 2 BL(CCW) 3 FL(CW) 4 BR(CW)
        hr, hp, hy = 0.5 * ur, 0.5 * up, 0.5 * uy
        t1 = T - hr + hp + hy
        t2 = T + hr - hp + hy
        t3 = T + hr + hp - hy
        t4 = T - hr - hp - hy
        hi = max(t1, t2, t3, t4)
        lo = min(t1, t2, t3, t4)
        if hi > 1.0 or lo < 0.0:
            span = hi - lo
            if span > 1.0:  # not enough room: scale roll/pitch/yaw, keep collective centred
                k = 1.0 / span
                t1, t2, t3, t4 = (0.5 + (t1 - T) * k, 0.5 + (t2 - T) * k, 0.5 + (t3 - T) * k, 0.5 + (t4 - T) * k)
                lo = min(t1, t2, t3, t4)
                hi = max(t1, t2, t3, t4)
            shift = (1.0 - hi) if hi > 1.0 else (-lo if lo < 0.0 else 0.0)
            t1 += shift
            t2 += shift
            t3 += shift
            t4 += shift
        c = 1.0 / self.v_ratio
        sq = math.sqrt
        d1 = sq(t1) * c if t1 > 0.0 else 0.0
        d2 = sq(t2) * c if t2 > 0.0 else 0.0
        d3 = sq(t3) * c if t3 > 0.0 else 0.0
        d4 = sq(t4) * c if t4 > 0.0 else 0.0
        return (d1 if d1 < 1.0 else 1.0, d2 if d2 < 1.0 else 1.0, d3 if d3 < 1.0 else 1.0, d4 if d4 < 1.0 else 1.0)
