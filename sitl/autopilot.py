"""ArduCopter-like autopilot flying the JSBSim F450 at 400 Hz.

Cascade as ArduCopter's (AC_PosControl → AC_AttitudeControl → AP_MotorsMatrix):

* 50 Hz: position (sqrt controller with WPNAV_ACCEL, speed limits WPNAV_SPEED / _UP / _DN) → velocity PI →
  acceleration → lean angles (ANGLE_MAX) and collective thrust (MOT_THST_HOVER, learnt by the thrust
  integrator, PSC_ACCZ_I).  Modes, the AUTO mission (:mod:`sitl.auto_mission`), land detector, arming and
  failsafes are evaluated here too.
* 400 Hz (:mod:`sitl.attitude`): angle P (ATC_ANG_*_P) → body-rate PID (ATC_RAT_*) → quad-X mixer in thrust
  space, linearised (thrust ∝ duty²) and compensated for battery voltage, roll/pitch before yaw.

Modes carry ArduCopter's ``custom_mode`` numbers (:data:`MODES`).  The paper's UAV (Sec. VI-A) flies its
mission with a companion computer in GUIDED (take-off, position targets, RTL) and AUTO.  Parameters (names,
defaults, MAVLink types of the ArduCopter release in :data:`sitl.params.RELEASE`) live in :mod:`sitl.params`,
the failsafes (GCS, radio, battery, EKF, fence) in :mod:`sitl.failsafe`.

The gains are ArduCopter's parameters with ArduCopter's defaults; the built-in's loops work in thrust
fraction, not in ArduCopter's normalised motor output, so each gain is scaled by a fixed plant factor
(:data:`GAIN_SCALE`) that makes the firmware default this F450's tuned response: doubling a parameter doubles
the loop gain, as on the real vehicle.

Everything here runs on simulation time only (same inputs, same seed → same trajectory to the bit), except
the ground-station link timeout, which runs on ``link_clock`` (wall time when the world is paced in real time).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable

from . import pilot_input
from .attitude import AttitudeControl
from .auto_mission import (
    AutoMission,
    MissionItem,
)
from .crash_check import CrashCheck
from .failsafe import Failsafes
from .flight_model import FT, FlightModel
from .params import PARAM_SPECS, Params, ParamSpec
from .sensors import Sensors

__all__ = ["ACCEPTED", "DENIED", "FAILED", "MODES", "MODE_NAMES", "PARAM_SPECS", "TEMPORARILY_REJECTED",
           "UNSUPPORTED", "Autopilot", "MissionItem", "ParamSpec", "Params"]

G = 9.80665
RTL_ALT_MIN_M = 0.3  # ArduCopter config.h RTL_ALT_MIN 30 cm

MODES: dict[str, int] = {
    "STABILIZE": 0, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9, "BRAKE": 17,
}
MODE_NAMES = {v: k for k, v in MODES.items()}
# Mode::allows_arming(): GUIDED from a ground station; AUTO only with AUTO_OPTIONS bit 0 (default 0), not modelled
ARMABLE = {"STABILIZE", "ALT_HOLD", "GUIDED", "LOITER"}
# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
# MAV_SEVERITY
SEV_CRITICAL, SEV_ERROR, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 3, 4, 5, 6
POSITION_MODES = {"GUIDED", "AUTO", "LOITER", "RTL", "BRAKE"}  # Mode::requires_GPS()
# parameter → factor from ArduCopter's default to this airframe's loop gain (thrust-fraction units)
GAIN_SCALE = {"ATC_RAT_RLL_P": 0.10 / 0.135, "ATC_RAT_RLL_I": 0.10 / 0.135, "ATC_RAT_RLL_D": 0.0025 / 0.0036,
              "ATC_RAT_PIT_P": 0.10 / 0.135, "ATC_RAT_PIT_I": 0.10 / 0.135, "ATC_RAT_PIT_D": 0.0025 / 0.0036,
              "ATC_RAT_YAW_P": 0.30 / 0.18, "ATC_RAT_YAW_I": 0.03 / 0.018, "PSC_VELZ_P": 4.0 / 5.0,
              "PSC_ACCZ_P": 1.0 / 0.5, "PSC_ACCZ_I": 0.5 / 1.0}


def _sqrt_ctrl(err: float, p: float, accel: float) -> float:
    """ArduPilot's sqrt controller: linear near zero, constant deceleration further out."""
    lin = accel / (p * p)
    if err > lin:
        return math.sqrt(2.0 * accel * (err - lin / 2.0))
    if err < -lin:
        return -math.sqrt(2.0 * accel * (-err - lin / 2.0))
    return p * err


class Autopilot(AutoMission, AttitudeControl):
    """Modes, mission, failsafes and the control cascade over a :class:`FlightModel` and :class:`Sensors`."""

    POSITION_MODES = POSITION_MODES

    def __init__(self, fm: FlightModel, sensors: Sensors, params: Params,
                 link_clock: Callable[[], float] | None = None):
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
        self._att_init()  # rate integrators (self.ir), derivative filter, previous rates
        self.v_ratio = 1.0
        self.takeoff_alt = None
        self.rtl_alt = 0.0  # m above home RTL returns at (computed on entry)
        self.phase = ""
        self.phase_t = 0.0
        self.land_t = 0.0
        self.maybe_T = None
        self.armed_idle_t = 0.0
        self.mission: list[MissionItem] = []
        self.mission_seq = 0
        self.mission_hold_until = None
        self.mission_reached_sent = -1
        self.failsafe = Failsafes(self, link_clock)
        self.crash = CrashCheck(self)
        self.params.listeners.append(self._on_param)
        self._load_gains()
        self.boot_text_sent = False
        self.pilot = pilot_input.PilotInput(params)  # h-simfx: RC receiver, overrides, LOITER/ALT_HOLD sticks

    # ------------------------------------------------------------------ parameters and messages
    def _on_param(self, name, value):
        self._load_gains()

    def _load_gains(self):
        p = self.params
        k = GAIN_SCALE
        self.k_ang = (p["ATC_ANG_RLL_P"], p["ATC_ANG_PIT_P"], p["ATC_ANG_YAW_P"])
        self.k_rate_p = (p["ATC_RAT_RLL_P"] * k["ATC_RAT_RLL_P"], p["ATC_RAT_PIT_P"] * k["ATC_RAT_PIT_P"],
                         p["ATC_RAT_YAW_P"] * k["ATC_RAT_YAW_P"])
        self.k_rate_i = (p["ATC_RAT_RLL_I"] * k["ATC_RAT_RLL_I"], p["ATC_RAT_PIT_I"] * k["ATC_RAT_PIT_I"],
                         p["ATC_RAT_YAW_I"] * k["ATC_RAT_YAW_I"])
        self.k_rate_d = (p["ATC_RAT_RLL_D"] * k["ATC_RAT_RLL_D"], p["ATC_RAT_PIT_D"] * k["ATC_RAT_PIT_D"])
        self._att_load_gains()
        # vertical: velocity P → acceleration; acceleration P scales it into thrust; the thrust integrator
        # (ArduCopter's PSC_ACCZ_I, plus PSC_VELZ_I) learns the hover thrust
        self.k_velz = p["PSC_VELZ_P"] * k["PSC_VELZ_P"]
        self.k_accz = p["PSC_ACCZ_P"] * k["PSC_ACCZ_P"]
        self.k_iz = p["PSC_ACCZ_I"] * k["PSC_ACCZ_I"] + p["PSC_VELZ_I"]
        self.angle_max = math.radians(p["ANGLE_MAX"] / 100.0)
        self.hover_T = p["MOT_THST_HOVER"] ** 2
        self.spin_arm = p["MOT_SPIN_ARM"]
        self.spin_min_T = p["MOT_SPIN_MIN"] ** 2
        self.wp_speed = p["WPNAV_SPEED"] / 100.0
        self.speed_up = p["WPNAV_SPEED_UP"] / 100.0
        self.speed_dn = p["WPNAV_SPEED_DN"] / 100.0
        self.accel_xy = p["WPNAV_ACCEL"] / 100.0
        self.loit_speed = p["LOIT_SPEED"] / 100.0
        self.loit_accel = p["LOIT_ACC_MAX"] / 100.0
        # pilot climb/descent limits (m/s) for stick input in ALT_HOLD / LOITER (RC override handlers)
        self.pilot_speed_up = p["PILOT_SPEED_UP"] / 100.0
        self.pilot_speed_dn = (p["PILOT_SPEED_DN"] or p["PILOT_SPEED_UP"]) / 100.0

    def text(self, severity: int, msg: str):
        self.events.append(("statustext", severity, msg))
        self.history.append((round(self.t, 4), "statustext", msg))

    def heartbeat(self, sysid: int) -> None:
        """A HEARTBEAT from system ``sysid`` arrived (GCS failsafe: only SYSID_MYGCS's count)."""
        self.failsafe.gcs_seen(sysid)

    def set_gcs_heartbeat(self, sysid: int | None = None) -> None:
        """A heartbeat from the ground station (default: from SYSID_MYGCS)."""
        self.failsafe.gcs_seen(int(self.params["SYSID_MYGCS"]) if sysid is None else sysid)

    def accept_packet(self, sysid: int) -> bool:
        """SYSID_ENFORCE: whether a message from ``sysid`` is listened to."""
        return self.failsafe.accept_packet(sysid)

    # failsafe flags (sitl.failsafe.Failsafes) under their old names
    fs_gcs = property(lambda self: self.failsafe.gcs)
    fs_batt_low = property(lambda self: self.failsafe.batt_low)
    fs_batt_crit = property(lambda self: self.failsafe.batt_crit)

    def position_ok(self) -> bool:
        """Copter::position_ok: the EKF has an absolute position and no EKF failsafe."""
        return self.ekf_ok and not self.failsafe.ekf

    def sensor_health(self) -> tuple[int, int, int]:
        """SYS_STATUS (present, enabled, health) MAV_SYS_STATUS_SENSOR bitmasks, GEOFENCE included."""
        return self.failsafe.sensor_health()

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

    # ------------------------------------------------------------------ commands (return MAV_RESULT, text)
    def prearm_failures(self) -> list[str]:
        """AP_Arming_Copter's failing checks for the current mode (without the "PreArm: "/"Arm: " prefix).

        With ``ARMING_CHECK`` 0 only the mandatory checks run (AP_Arming_Copter::mandatory_checks: the position
        estimate a mode or a fence needs); the failsafe, GNSS-fix, HDOP and battery checks are skipped.
        """
        why = []
        checks = self.params["ARMING_CHECK"] != 0
        fs = self.failsafe.prearm_failure() if checks else None
        if fs:
            why.append(fs)
        fence_gps = bool(self.params["FENCE_ENABLE"]) and bool(int(self.params["FENCE_TYPE"]) & 2)  # circle fence
        if self.mode in POSITION_MODES or fence_gps:
            fix = self.sensors.last_fix
            if checks and (fix is None or fix.fix_type < 3):
                why.append("GPS 1: Bad fix")
            elif not self.position_ok():
                why.append("Need Position Estimate" if self.mode in POSITION_MODES else
                           "Fence enabled, need position estimate")
            elif checks and fix is not None and fix.hdop > 2.0:
                why.append("High GPS HDOP")
        if checks and self.fm.battery.voltage < self.params["BATT_ARM_VOLT"]:
            why.append("Battery 1 below minimum arming voltage")
        return why

    def prearm_failure(self) -> str | None:
        """The first pre-arm failure as reported while disarmed ("PreArm: ..."), or None."""
        why = self.prearm_failures()
        return f"PreArm: {why[0]}" if why else None

    def arm(self, force: bool = False) -> tuple[int, str | None]:
        """Arm; refusals are sent as AP_Arming does on an arm attempt: "Arm: ..." at MAV_SEVERITY_CRITICAL.

        AP_Arming::arm: the pre-arm checks first (every failing one reported), then arm_checks, which refuses a
        mode that does not allow arming ("Arm: RTL mode not armable"); a forced arm runs only the mandatory
        checks and no mode check.
        """
        if self.armed:
            return ACCEPTED, None
        if force:
            why = [w for w in self.prearm_failures() if w.startswith(("Need Position", "Fence enabled"))]
        else:
            why = self.prearm_failures()
            if not why and self.mode not in ARMABLE:
                why = [f"{self.mode} mode not armable"]
        if why:
            for w in why:
                self.text(SEV_CRITICAL, f"Arm: {w}")
            return FAILED, None
        if not force and self.params["ARMING_CHECK"] == 0:
            self.text(SEV_WARNING, "Warning: Arming Checks Disabled")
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
        """Copter::set_mode: any mode while disarmed; armed, position modes need a position estimate.

        Re-selecting the current mode changes nothing (an RTL stays in its phase), except AUTO, which
        restarts the current item.  Refusals go out as "Mode change to X failed: why" (MAV_SEVERITY_WARNING).
        """
        if name not in MODES:
            return UNSUPPORTED, None
        if name == self.mode and name != "AUTO":
            return ACCEPTED, None
        if self.armed and name in POSITION_MODES and not self.position_ok():
            self.text(SEV_WARNING, f"Mode change to {name} failed: requires position")
            return FAILED, None
        if name == "AUTO" and self.armed and not self.mission_nav_items():
            self.text(SEV_WARNING, "Mode change to AUTO failed: init failed")
            return FAILED, None
        self.mode = name
        self.phase, self.phase_t = "", self.t
        self.yaw_rate_cmd = None
        self.tgt_vel = None
        if name in ("GUIDED", "LOITER", "BRAKE", "ALT_HOLD"):
            self.tgt_pos = list(self.pos)  # hold here
            self.speed_xy = self.wp_speed
        elif name == "AUTO":
            self.mission_seq = max(1, self.mission_seq) if self.mission_seq < len(self.mission) else 1
            self._start_item()
        elif name == "RTL":
            self.phase = "climb"
            self.rtl_alt = self._rtl_return_alt()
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

    def _rtl_update(self) -> bool:
        """RTL state machine (also used by the NAV_RTL mission item); True when landed or at final alt."""
        rtl_alt = self.rtl_alt
        ph = self.phase if self.mode == "RTL" else getattr(self, "rtl_phase", "climb")

        def setp(p):
            if self.mode == "RTL":
                self.phase = p
            else:
                self.rtl_phase = p
            self.phase_t = self.t

        if ph in ("", "climb"):
            self.tgt_pos = [self.pos[0], self.pos[1], -rtl_alt]
            if self.rel_alt() >= rtl_alt - 0.5:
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

    def _rtl_return_alt(self) -> float:
        """ModeRTL::compute_return_target: the altitude above home (m) RTL returns at.

        The floor is the current altitude plus RTL_CLIMB_MIN, at least RTL_ALT_MIN (0.3 m); the target is RTL_ALT,
        at least that floor; RTL_CONE_SLOPE (from 0.5, RTL_MIN_CONE_SLOPE) lowers it near home to the distance
        from home times the slope, not below the floor; the altitude fence (FENCE_ENABLE and FENCE_TYPE bit 1)
        caps it at FENCE_ALT_MAX less FENCE_MARGIN; it is never below the current altitude.
        """
        p = self.params
        cur = self.rel_alt()
        floor = max(RTL_ALT_MIN_M, cur + max(0.0, p["RTL_CLIMB_MIN"] / 100.0))
        target = max(p["RTL_ALT"] / 100.0, floor)
        slope = p["RTL_CONE_SLOPE"]
        if slope >= 0.5:
            target = min(target, max(math.hypot(self.pos[0], self.pos[1]) * slope, floor))
        if p["FENCE_ENABLE"] and int(p["FENCE_TYPE"]) & 1:
            target = min(target, p["FENCE_ALT_MAX"] - p["FENCE_MARGIN"])
        return max(target, cur)

    def _land_descent(self):
        """Descend at LAND_SPEED_HIGH (0: WPNAV_SPEED_DN) above LAND_ALT_LOW, LAND_SPEED below; position held."""
        p = self.params
        high = p["LAND_SPEED_HIGH"] / 100.0 or self.speed_dn
        self.land_rate = high if self.rel_alt() > p["LAND_ALT_LOW"] / 100.0 else p["LAND_SPEED"] / 100.0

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
        self.failsafe.update()
        self.crash.update(dt)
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
        elif mode == "GUIDED" and self.tgt_vel is not None and self.t - self.tgt_vel_t > pv["GUID_TIMEOUT"]:
            self.tgt_vel = [0.0, 0.0, 0.0]  # velocity commands time out after GUID_TIMEOUT, as ArduCopter's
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
            lim = self.loit_speed if mode == "LOITER" else \
                (self.wp_speed if mode in ("BRAKE", "LAND") else self.speed_xy)
            vs = min(lim, _sqrt_ctrl(dist, kp, self.accel_xy)) if dist > 1e-6 else 0.0
            vdx, vdy = (ex / dist * vs, ey / dist * vs) if dist > 1e-6 else (0.0, 0.0)
        yaw = self._psi()
        if vdx is None:
            ax = ay = 0.0
            self.iv = [0.0, 0.0]
        else:
            # acceleration-limited velocity demand (WPNAV_ACCEL); BRAKE stops harder
            amax = (self.loit_accel if mode == "LOITER" else self.accel_xy * (2.0 if mode == "BRAKE" else 1.0)) * dt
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
            # yaw: face the next waypoint on long legs (WP_YAW_BEHAVIOR 1, 3; 2: except in RTL)
            yaw_beh = pv["WP_YAW_BEHAVIOR"]
            if mode in ("AUTO", "RTL", "GUIDED") and yaw_beh and tv is None \
                    and not (yaw_beh == 2 and mode == "RTL") and not getattr(self, "yaw_fixed", False):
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
        self.iz = max(-0.2, min(0.2, self.iz + self.k_iz * ez_v * dt * self.hover_T))
        az = self.k_velz * (self.v_des[2] - vel[2])  # down-positive acceleration demand
        tilt = max(0.5, math.cos(self._phi()) * math.cos(self._theta()))
        T = (self.hover_T * (1.0 - self.k_accz * az / G) + self.iz) / tilt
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
