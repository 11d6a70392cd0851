"""ArduCopter's failsafes for the built-in autopilot: GCS, radio, battery, EKF and fence.

Each follows ArduCopter 4.6 (the release in :data:`sitl.params.RELEASE`): the same parameters, the same
triggers, the same deviations from the configured action and the same STATUSTEXTs:

* **GCS** (``ArduCopter/events.cpp`` failsafe_gcs_*, ``GCS_Common.cpp`` handle_heartbeat): only HEARTBEATs
  whose system id is ``SYSID_MYGCS`` (and RC_CHANNELS_OVERRIDE / MANUAL_CONTROL from it) refresh the timer;
  nothing happens before the first one; after ``FS_GCS_TIMEOUT`` without one the ``FS_GCS_ENABLE`` action runs
  (armed) and arming is refused ("GCS failsafe on") until one comes back.  The timer runs on the autopilot's
  *link clock*: sim time by default, the wall clock when the harness paces the world in real time (a ground
  station's 1 Hz heartbeat is 1 Hz of wall time whatever the speed-up).
* **Radio** (``radio.cpp``, ``events.cpp`` failsafe_radio_*): the RC receiver is modelled as present with the
  throttle at 1000 µs; :attr:`Failsafes.rc_lost` (no pulses, SIM_RC_FAIL) or a throttle below ``FS_THR_VALUE``
  triggers ``FS_THR_ENABLE``'s action.
* **Battery** (``AP_BattMonitor_Backend::update_failsafes``, ``Copter::handle_battery_failsafe``): voltage below
  ``BATT_LOW_VOLT`` / ``BATT_CRT_VOLT`` for ``BATT_LOW_TIMER`` s, or remaining capacity below ``BATT_LOW_MAH``
  / ``BATT_CRT_MAH`` at once; armed only; ``BATT_FS_LOW_ACT`` / ``BATT_FS_CRT_ACT``.
* **EKF** (``ekf_check.cpp``): without a 3-D GNSS fix the position and velocity variances of the modelled EKF
  grow by 1/``EKF_DR_S`` per second; above ``FS_EKF_THRESH`` for 1 s: "EKF variance", position lost,
  ``FS_EKF_ACTION`` in modes that need a position.
* **Fence** (``AC_Fence.cpp``, ``ArduCopter/fence.cpp``): keep-in circle of ``FENCE_RADIUS`` around home and
  ``FENCE_ALT_MAX`` above home (``FENCE_TYPE`` bits 2 and 1), checked when ``FENCE_ENABLE``; a breach runs
  ``FENCE_ACTION`` (LAND when more than 100 m outside), then a backup fence 20 m further out; texts "Circle
  fence breached" / "Fence breach cleared"; polygons and the minimum-altitude fence are not modelled.

Actions are ArduCopter's ``FailsafeAction`` numbers; SmartRTL and DO_LAND_START are not available in the
built-in, so their actions fall back as ArduCopter's do when those are unavailable (RTL, then LAND).
"""

from __future__ import annotations

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as _mav

# ArduCopter FailsafeAction
NONE, LAND, RTL, SMARTRTL, SMARTRTL_LAND, TERMINATE, AUTO_DO_LAND_START, BRAKE_LAND = range(8)
# FS_GCS_ENABLE / FS_THR_ENABLE value → FailsafeAction
GCS_ACTIONS = {0: NONE, 1: RTL, 2: RTL, 3: SMARTRTL, 4: SMARTRTL_LAND, 5: LAND, 6: AUTO_DO_LAND_START, 7: BRAKE_LAND}
THR_ACTIONS = {0: NONE, 1: RTL, 2: RTL, 3: LAND, 4: SMARTRTL, 5: SMARTRTL_LAND, 6: AUTO_DO_LAND_START, 7: BRAKE_LAND}
# FENCE_ACTION → FailsafeAction (0 report only)
FENCE_ACTIONS = {0: NONE, 1: RTL, 2: LAND, 3: SMARTRTL, 4: BRAKE_LAND, 5: SMARTRTL_LAND}
# FS_OPTIONS bits
RC_CONTINUE_IF_AUTO, GCS_CONTINUE_IF_AUTO, RC_CONTINUE_IF_GUIDED, CONTINUE_IF_LANDING = 1, 2, 4, 8
GCS_CONTINUE_IF_PILOT_CONTROL = 16
# FENCE_TYPE bits
FENCE_ALT_MAX, FENCE_CIRCLE, FENCE_POLYGON, FENCE_ALT_MIN = 1, 2, 4, 8
FENCE_GIVE_UP_DISTANCE_M = 100.0  # AC_FENCE_GIVE_UP_DISTANCE
FENCE_BACKUP_DISTANCE_M = 20.0  # AC_FENCE_CIRCLE_RADIUS_BACKUP_DISTANCE / AC_FENCE_ALT_MAX_BACKUP_DISTANCE
EKF_DR_S = 10.0  # modelled EKF: normalised variance grows to 1 in this many seconds without a 3-D fix
EKF_CHECK_ITERATIONS = 10  # ekf_check at 10 Hz: 1 s of bad variance
GNSS_STALE_S = 1.0  # a fix older than this counts as lost
AUTOPILOT_MODES = {"AUTO", "GUIDED", "RTL", "LAND"}  # Mode::is_autopilot(); the rest are pilot-controlled
SEV_CRITICAL, SEV_WARNING, SEV_NOTICE = 2, 4, 5
S = _mav
# SYS_STATUS sensors this vehicle has (MAV_SYS_STATUS_SENSOR bits); the fence bit is added when configured
SENSORS = (S.MAV_SYS_STATUS_SENSOR_3D_GYRO | S.MAV_SYS_STATUS_SENSOR_3D_ACCEL | S.MAV_SYS_STATUS_SENSOR_3D_MAG
           | S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | S.MAV_SYS_STATUS_SENSOR_GPS
           | S.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | S.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | S.MAV_SYS_STATUS_SENSOR_YAW_POSITION | S.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | S.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | S.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | S.MAV_SYS_STATUS_AHRS | S.MAV_SYS_STATUS_SENSOR_BATTERY | S.MAV_SYS_STATUS_PREARM_CHECK)


def fence_names(bits: int) -> str:
    """AC_Fence::get_fence_names: "Circle fence", "Max Alt and Circle fences" …"""
    names = [n for b, n in ((1, "Max Alt"), (2, "Circle"), (4, "Polygon"), (8, "Min Alt")) if bits & b]
    text = names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]
    return text + (" fences" if len(names) > 1 else " fence")


class Failsafes:
    """The failsafe state of one autopilot and the checks that change it.

    Parameters
    ----------
    ap : sitl.autopilot.Autopilot
        The vehicle (modes, arming, position, battery, parameters, ``text``).
    link_clock : callable returning s, optional
        Clock of the ground-station link timeout; default the autopilot's simulation time.
    """

    def __init__(self, ap, link_clock: Callable[[], float] | None = None):
        self.ap = ap
        self.link_clock = link_clock or (lambda: ap.t)
        self.gcs = self.radio = self.batt_low = self.batt_crit = self.ekf = False
        self.gcs_last_seen: float | None = None
        self.rc_lost = False  # no RC pulses (SIM_RC_FAIL 1)
        self.rc_throttle_pwm = 1000  # throttle channel input, µs
        self.batt_low_since: float | None = None
        self.batt_crit_since: float | None = None
        self.batt_filt = ap.fm.battery.voltage
        self.ekf_variance = 0.0
        self.ekf_fail_count = 0
        self.fence_breaches = 0  # FENCE_TYPE bits currently breached
        self.fence_backup = {FENCE_CIRCLE: 0.0, FENCE_ALT_MAX: 0.0}
        self._n = 0

    # ---------------------------------------------------------------- inputs
    def gcs_seen(self, sysid: int) -> None:
        """A HEARTBEAT (or RC_CHANNELS_OVERRIDE / MANUAL_CONTROL) from ``sysid``: refreshes the GCS timer if it is
        SYSID_MYGCS's."""
        if sysid == int(self.ap.params.values["SYSID_MYGCS"]):
            self.gcs_last_seen = self.link_clock()

    def accept_packet(self, sysid: int) -> bool:
        """SYSID_ENFORCE: with 1, only this vehicle's own components and SYSID_MYGCS are listened to."""
        p = self.ap.params.values
        return not p["SYSID_ENFORCE"] or sysid in (int(p["SYSID_THISMAV"]), int(p["SYSID_MYGCS"]))

    # ---------------------------------------------------------------- the checks (outer loop, 50 Hz)
    def update(self) -> None:
        self._battery()
        self._n += 1
        if self._n % 5 == 0:  # 10 Hz, as ArduCopter's scheduler runs these checks
            self._gcs()
            self._radio()
            self._ekf()
            self._fence()

    def _battery(self):
        ap, p = self.ap, self.ap.params.values
        b = ap.fm.battery
        self.batt_filt += (b.voltage - self.batt_filt) * 0.02
        if not ap.armed:
            self.batt_low_since = self.batt_crit_since = None
            return
        remaining = p["BATT_CAPACITY"] - b.consumed_mah
        low_v = p["BATT_LOW_VOLT"] > 0 and self.batt_filt < p["BATT_LOW_VOLT"]
        crit_v = p["BATT_CRT_VOLT"] > 0 and self.batt_filt < p["BATT_CRT_VOLT"]
        t, timer = ap.t, p["BATT_LOW_TIMER"]
        self.batt_low_since = (self.batt_low_since if self.batt_low_since is not None else t) if low_v else None
        self.batt_crit_since = (self.batt_crit_since if self.batt_crit_since is not None else t) if crit_v else None
        crit = (crit_v and timer > 0 and t - self.batt_crit_since > timer) or \
            (p["BATT_CRT_MAH"] > 0 and remaining < p["BATT_CRT_MAH"])
        low = (low_v and timer > 0 and t - self.batt_low_since > timer) or \
            (p["BATT_LOW_MAH"] > 0 and remaining < p["BATT_LOW_MAH"])
        if crit and not self.batt_crit:
            self.batt_crit = self.batt_low = True
            self._battery_event("critical", p["BATT_FS_CRT_ACT"])
        elif low and not self.batt_low:
            self.batt_low = True
            self._battery_event("low", p["BATT_FS_LOW_ACT"])

    def _battery_event(self, level: str, action: float):
        ap = self.ap
        ap.text(SEV_WARNING, f"Battery 1 is {level} {self.batt_filt:.2f}V used {ap.fm.battery.consumed_mah:.0f} mAh")
        action = int(action)
        if self._should_disarm():
            ap.disarm(force=True, reason="battery failsafe")
            ap.text(SEV_WARNING, "Battery Failsafe - Disarming")
            return
        if self._is_landing() and self._option(CONTINUE_IF_LANDING) and action != NONE:
            action = LAND
            ap.text(SEV_WARNING, "Battery Failsafe - Continuing Landing")
        else:
            ap.text(SEV_WARNING, "Battery Failsafe")
        self.do_action(action)

    def _gcs(self):
        ap, p = self.ap, self.ap.params.values
        if not p["FS_GCS_ENABLE"] or self.gcs_last_seen is None:
            return
        lost = self.link_clock() - self.gcs_last_seen > p["FS_GCS_TIMEOUT"]
        if not lost and self.gcs:
            self.gcs = False
            ap.text(SEV_WARNING, "GCS Failsafe Cleared")
        elif lost and not self.gcs:
            self.gcs = True
            self._gcs_event(int(p["FS_GCS_ENABLE"]))

    def _gcs_event(self, enable: int):
        ap = self.ap
        action = GCS_ACTIONS.get(enable, RTL)
        if not ap.armed:
            action = NONE
            ap.text(SEV_WARNING, "GCS Failsafe")
        elif self._should_disarm():
            ap.disarm(force=True, reason="GCS failsafe")
            action = NONE
            ap.text(SEV_WARNING, "GCS Failsafe - Disarming")
        elif self._is_landing() and (self.batt_low or self.batt_crit):
            ap.text(SEV_WARNING, "GCS + Battery Failsafe - Continuing Landing")
            action = LAND
        elif self._is_landing() and self._option(CONTINUE_IF_LANDING):
            ap.text(SEV_WARNING, "GCS Failsafe - Continuing Landing")
            action = LAND
        elif ap.mode == "AUTO" and self._option(GCS_CONTINUE_IF_AUTO):
            ap.text(SEV_WARNING, "GCS Failsafe - Continuing Auto Mode")
            action = NONE
        elif self._option(GCS_CONTINUE_IF_PILOT_CONTROL) and ap.mode not in AUTOPILOT_MODES:
            ap.text(SEV_WARNING, "GCS Failsafe - Continuing Pilot Control")
            action = NONE
        else:
            ap.text(SEV_WARNING, "GCS Failsafe")
        self.do_action(action)

    def _radio(self):
        ap, p = self.ap, self.ap.params.values
        if not p["FS_THR_ENABLE"]:
            if self.radio:
                self.radio = False
                ap.text(SEV_WARNING, "Radio Failsafe Cleared")
            return
        # the receiver the pilot-input model has (sitl/pilot_input.py): no pulses after it was seen (SIM_RC_FAIL 1)
        # or the throttle below FS_THR_VALUE; no receiver ever, no radio failsafe (as ArduCopter)
        lost = self.rc_lost or ap.pilot.radio_failsafe(ap.t)
        if not lost and self.radio:
            self.radio = False
            ap.text(SEV_WARNING, "Radio Failsafe Cleared")
        elif lost and not self.radio:
            self.radio = True
            if ap.armed:
                self._radio_event(int(p["FS_THR_ENABLE"]))

    def _radio_event(self, enable: int):
        ap = self.ap
        action = THR_ACTIONS.get(enable, LAND)
        if self._should_disarm():
            ap.text(SEV_WARNING, "Radio Failsafe - Disarming")
            ap.disarm(force=True, reason="radio failsafe")
            action = NONE
        elif self._is_landing() and (self.batt_low or self.batt_crit):
            ap.text(SEV_WARNING, "Radio + Battery Failsafe - Continuing Landing")
            action = LAND
        elif self._is_landing() and self._option(CONTINUE_IF_LANDING):
            ap.text(SEV_WARNING, "Radio Failsafe - Continuing Landing")
            action = LAND
        elif ap.mode == "AUTO" and self._option(RC_CONTINUE_IF_AUTO):
            ap.text(SEV_WARNING, "Radio Failsafe - Continuing Auto Mode")
            action = NONE
        elif ap.mode == "GUIDED" and self._option(RC_CONTINUE_IF_GUIDED) and ap.params["FS_GCS_ENABLE"]:
            ap.text(SEV_WARNING, "Radio Failsafe - Continuing Guided Mode")
            action = NONE
        else:
            ap.text(SEV_WARNING, "Radio Failsafe")
        self.do_action(action)

    def gnss_ok(self) -> bool:
        """A 3-D fix no older than GNSS_STALE_S."""
        fix = self.ap.sensors.last_fix
        return fix is not None and fix.fix_type >= 3 and self.ap.t - fix.t <= GNSS_STALE_S

    def _ekf(self):
        ap = self.ap
        if self.gnss_ok():
            self.ekf_variance = 0.0
        else:  # dead reckoning, and on once the EKF stopped aiding (sensors' nav_position_ok): the variance grows
            self.ekf_variance = min(2.0, self.ekf_variance + 0.1 / EKF_DR_S)
        thresh = ap.params.values["FS_EKF_THRESH"]
        bad = thresh > 0 and self.ekf_variance >= thresh
        if bad:
            self.ekf_fail_count = min(EKF_CHECK_ITERATIONS, self.ekf_fail_count + 1)
            if self.ekf_fail_count >= EKF_CHECK_ITERATIONS and not self.ekf:
                ap.text(SEV_CRITICAL, "EKF variance")
                self._ekf_event()
        elif self.ekf_fail_count > 0:
            self.ekf_fail_count -= 1
            if self.ekf_fail_count == 0 and self.ekf:
                self.ekf = False
                ap.text(SEV_CRITICAL, "EKF failsafe cleared")

    def _ekf_event(self):
        ap = self.ap
        self.ekf = True
        if not ap.armed or ap.mode == "LAND":
            return
        action = int(ap.params["FS_EKF_ACTION"])
        if ap.mode not in ap.POSITION_MODES and action != 3:
            return
        if action == 2 and not self.radio and ap.set_mode("ALT_HOLD")[0] == 0:
            return
        ap.set_mode("LAND")

    def _fence(self):
        ap, p = self.ap, self.ap.params.values
        if not p["FENCE_ENABLE"] or not ap.home_set:
            if self.fence_breaches:
                self.fence_breaches = 0
                self.fence_backup = {FENCE_CIRCLE: 0.0, FENCE_ALT_MAX: 0.0}
            return
        types = int(p["FENCE_TYPE"])
        new = 0
        dist_out = 0.0
        checks = ((FENCE_CIRCLE, math.hypot(ap.pos[0], ap.pos[1]), p["FENCE_RADIUS"]),
                  (FENCE_ALT_MAX, ap.rel_alt(), p["FENCE_ALT_MAX"]))
        for bit, value, limit in checks:
            if not types & bit:
                continue
            if value >= limit:
                backup = self.fence_backup[bit]
                if not self.fence_breaches & bit or (backup > 0 and value >= backup):
                    new |= bit
                    self.fence_breaches |= bit
                    self.fence_backup[bit] = value + FENCE_BACKUP_DISTANCE_M
                    dist_out = max(dist_out, value - limit)
            elif self.fence_breaches & bit:
                self.fence_breaches &= ~bit
                self.fence_backup[bit] = 0.0
                if not self.fence_breaches and not ap.landed:
                    ap.text(SEV_NOTICE, "Fence breach cleared")
        if not new or not ap.armed:
            return
        if not ap.landed:
            ap.text(SEV_NOTICE, f"{fence_names(new)} breached")
        action = FENCE_ACTIONS.get(int(p["FENCE_ACTION"]), RTL)
        if action == NONE:
            return
        if ap.landed:
            ap.disarm(force=True, reason="fence breach")
        elif dist_out > FENCE_GIVE_UP_DISTANCE_M:
            ap.set_mode("LAND")
        else:
            self.do_action(action)

    # ---------------------------------------------------------------- actions
    def do_action(self, action: int) -> None:
        """ArduCopter's Copter::do_failsafe_action for one FailsafeAction number."""
        ap = self.ap
        if action == NONE:
            return
        if action == TERMINATE:
            ap.disarm(force=True, reason="failsafe terminate")
            return
        if action == SMARTRTL:
            ap.text(SEV_WARNING, "SmartRTL Unavailable, Trying RTL Mode")
            action = RTL
        elif action == SMARTRTL_LAND:
            ap.text(SEV_WARNING, "SmartRTL Unavailable, Using Land Mode")
            action = LAND
        elif action == AUTO_DO_LAND_START:
            ap.text(SEV_WARNING, "Trying RTL Mode")
            action = RTL
        if action == BRAKE_LAND and ap.set_mode("BRAKE")[0] == 0:
            return
        if action == RTL and ap.set_mode("RTL")[0] == 0:  # already in RTL: stays in RTL
            return
        if ap.mode != "LAND":
            ap.set_mode("LAND")

    def _option(self, bit: int) -> bool:
        return bool(int(self.ap.params.values["FS_OPTIONS"]) & bit)

    def _should_disarm(self) -> bool:
        """Copter::should_disarm_on_failsafe: on the ground (AUTO: and the mission not started)."""
        return self.ap.armed and self.ap.landed

    def _is_landing(self) -> bool:
        ap = self.ap
        return ap.mode == "LAND" or (ap.mode == "RTL" and ap.phase == "final") or \
            (ap.mode == "AUTO" and ap.phase in ("land_fly", "land"))

    # ---------------------------------------------------------------- arming
    def prearm_failure(self) -> str | None:
        """The first failsafe that refuses arming, as AP_Arming_Copter words it (without the prefix)."""
        p = self.ap.params.values
        if self.gcs:
            return "GCS failsafe on"
        if p["FS_THR_ENABLE"] and (self.radio or self.rc_lost or self.ap.pilot.radio_failsafe(self.ap.t)):
            return "Throttle below failsafe"
        if self.batt_low or self.batt_crit:
            return "Battery 1 low voltage failsafe"
        if p["FENCE_ENABLE"] and self.fence_breaches:
            return f"Vehicle breaching {fence_names(self.fence_breaches)}"
        return None

    @property
    def fence_present(self) -> bool:
        return bool(int(self.ap.params.values["FENCE_TYPE"]) & (FENCE_CIRCLE | FENCE_ALT_MAX | FENCE_ALT_MIN))

    @property
    def fence_enabled(self) -> bool:
        p = self.ap.params.values
        return self.fence_present and bool(p["FENCE_ENABLE"]) and int(p["FENCE_ACTION"]) != 0

    def sensor_health(self) -> tuple[int, int, int]:
        """SYS_STATUS (present, enabled, health) MAV_SYS_STATUS_SENSOR bitmasks, GEOFENCE included."""
        fs, ap = self, self.ap
        present = enabled = health = SENSORS
        if not ap.ekf_ok or fs.ekf:
            health &= ~S.MAV_SYS_STATUS_AHRS
        if not fs.gnss_ok() or not ap.ekf_ok:
            health &= ~S.MAV_SYS_STATUS_SENSOR_GPS
        if ap.prearm_failure() is not None:
            health &= ~S.MAV_SYS_STATUS_PREARM_CHECK
        if fs.batt_low or fs.batt_crit:
            health &= ~S.MAV_SYS_STATUS_SENSOR_BATTERY
        # GCS::update_sensor_status_flags with AC_Fence::sys_status_*: present with a circle or altitude fence
        # configured, enabled when also FENCE_ENABLE and an action, healthy unless breached (also when absent)
        fence = S.MAV_SYS_STATUS_GEOFENCE
        if fs.fence_present:
            present |= fence
            if fs.fence_enabled:
                enabled |= fence
        if not (fs.fence_present and ap.params["FENCE_ENABLE"] and fs.fence_breaches):
            health |= fence
        return present, enabled, health
