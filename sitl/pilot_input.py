"""Pilot input as ArduCopter takes it: RC receiver, RC_CHANNELS_OVERRIDE, MANUAL_CONTROL, and the stick laws of
LOITER and ALT_HOLD.

Channels (ArduCopter ``RCMAP_*`` defaults): 1 roll, 2 pitch, 3 throttle, 4 yaw; PWM 1100..1900 with trim 1500
(``RCn_MIN/TRIM/MAX`` defaults) and the dead zones ArduCopter sets (``Copter::init_rc_in``: 20 us on roll,
pitch and yaw, 30 us at the bottom of the throttle).  Pitch is ArduPilot's sense: below trim = stick forward =
nose down.

* ``RC_CHANNELS_OVERRIDE`` (GCS_MAVLINK::handle_rc_channels_override): accepted only from the GCS system id
  (``MAV_GCS_SYSID``, earlier ``SYSID_MYGCS``); per channel 0 releases channels 1..8 to the radio and
  UINT16_MAX leaves them unchanged; on 9..18, 0 and UINT16_MAX leave them unchanged and UINT16_MAX-1 releases.
* ``MANUAL_CONTROL`` (GCS_MAVLINK::handle_manual_control, Copter's ``handle_manual_control_axes``): ``target``
  must be our system id; x → pitch (reversed: +1000 is stick forward), y → roll, r → yaw, each -1000..1000
  over RCn_MIN..RCn_MAX, z → throttle 0..1000 over RC3_MIN..RC3_MAX; INT16_MAX marks an axis unused.
* Overrides time out ``RC_OVERRIDE_TIME`` s (default 3; -1 never, 0 ignores overrides) after the last one:
  the channels go back to the receiver.

The simulated receiver: the built-in vehicle flies without a transmitter unless told otherwise (the harness's
rehearsal is RC-less, so a ground station's LOITER holds position); a receiver appears once an override
arrives or SIM_RC_FAIL is set, with all sticks centred and the throttle at mid-stick (hands off).  Where
ArduPilot's SITL rests the throttle at 1000 us, this one rests it at 1500 us so that LOITER/ALT_HOLD hold.
SIM_RC_FAIL 1 stops its pulses, 2 sends every channel at 1500 us and the throttle at 950 us (SITL.cpp).

Stick laws (ArduCopter 4.x ``Mode::get_pilot_desired_climb_rate``, ``get_pilot_desired_lean_angles``,
``get_pilot_desired_yaw_rate``):

* throttle → climb rate: 0 inside ``THR_DZ`` around mid-stick, rising linearly to ``PILOT_SPEED_UP`` at full
  stick and ``PILOT_SPEED_DN`` (0: PILOT_SPEED_UP) at zero stick; no pilot climb in radio failsafe;
* ALT_HOLD: roll/pitch stick → lean angle, full stick = ``ANGLE_MAX``, the two limited to a circle;
* LOITER: roll/pitch stick → desired horizontal velocity in the body's heading, full stick = ``LOIT_SPEED``,
  reached at ``LOIT_ACC_MAX``; released sticks brake at ``LOIT_BRK_ACCEL`` and the vehicle holds where it stops;
* yaw stick → yaw rate, full stick = ``PILOT_Y_RATE`` deg/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .params import PARAM_SPECS, ParamSpec

# ArduCopter defaults; registered only where the autopilot's table has no entry of its own.
PILOT_PARAM_SPECS: dict[str, ParamSpec] = {
    "RC_OVERRIDE_TIME": ParamSpec(3.0, -1, 120, False, "s an RC override lasts (-1: forever, 0: ignored)"),
    "RCMAP_ROLL": ParamSpec(1, 1, 16, True, "roll input channel"),
    "RCMAP_PITCH": ParamSpec(2, 1, 16, True, "pitch input channel"),
    "RCMAP_THROTTLE": ParamSpec(3, 1, 16, True, "throttle input channel"),
    "RCMAP_YAW": ParamSpec(4, 1, 16, True, "yaw input channel"),
    "THR_DZ": ParamSpec(100, 0, 300, True, "throttle dead zone around mid-stick (0..1000 scale)"),
    "PILOT_SPEED_UP": ParamSpec(250, 50, 500, False, "cm/s pilot maximum climb rate"),
    "PILOT_SPEED_DN": ParamSpec(0, 0, 500, False, "cm/s pilot maximum descent rate (0: PILOT_SPEED_UP)"),
    "PILOT_Y_RATE": ParamSpec(202.5, 1, 500, False, "deg/s pilot yaw rate at full stick"),
    "LOIT_SPEED": ParamSpec(1250, 20, 3500, False, "cm/s LOITER maximum horizontal speed"),
    "LOIT_ACC_MAX": ParamSpec(500, 100, 981, False, "cm/s/s LOITER maximum correction acceleration"),
    "LOIT_BRK_ACCEL": ParamSpec(250, 25, 250, False, "cm/s/s LOITER braking acceleration"),
}
#: The pilot-input parameters the ArduCopter table (sitl/params.py) does not define itself: added to each
#: vehicle's Params with ``extra_specs``.
PILOT_EXTRA_SPECS = {k: v for k, v in PILOT_PARAM_SPECS.items() if k not in PARAM_SPECS}

RC_MIN, RC_TRIM, RC_MAX = 1100, 1500, 1900
RC_DZ, THR_BOTTOM_DZ = 20, 30
N_CHANNELS = 16  # what the simulated receiver delivers (SIM_RC_CHANCOUNT default 16)
UINT16_MAX, INT16_MAX = 65535, 32767


@dataclass(frozen=True)
class PilotDemand:
    """What the sticks ask of the controllers this 50 Hz tick; None fields leave the mode's own targets."""

    lean: tuple[float, float] | None = None  # (roll, pitch) rad, ALT_HOLD
    vel_ne: tuple[float, float] | None = None  # m/s north/east, LOITER
    climb: float | None = None  # m/s up
    yaw_rate: float | None = None  # rad/s


def _stick(pwm: int) -> float:
    """-1..1 from a PWM with the roll/pitch/yaw dead zone about trim (RC_Channel::pwm_to_angle_dz_trim)."""
    if pwm > RC_TRIM + RC_DZ:
        return min(1.0, (pwm - RC_TRIM - RC_DZ) / (RC_MAX - RC_TRIM - RC_DZ))
    if pwm < RC_TRIM - RC_DZ:
        return max(-1.0, (pwm - RC_TRIM + RC_DZ) / (RC_TRIM - RC_DZ - RC_MIN))
    return 0.0


def throttle_control_in(pwm: int) -> float:
    """0..1000 from the throttle PWM with ArduCopter's 30 us bottom dead zone (RC_Channel::pwm_to_range_dz)."""
    lo = RC_MIN + THR_BOTTOM_DZ
    return min(1000.0, max(0.0, (pwm - lo) * 1000.0 / (RC_MAX - lo)))


def climb_rate(thr_in: float, speed_up: float, speed_dn: float, dz: float) -> float:
    """Pilot's climb rate (m/s, up positive) for throttle ``thr_in`` 0..1000 (Mode::get_pilot_desired_climb_rate)."""
    mid = 500.0
    top, bottom = mid + dz, mid - dz
    if thr_in < bottom:
        return speed_dn * (thr_in - bottom) / bottom
    if thr_in > top:
        return speed_up * (thr_in - top) / (1000.0 - top)
    return 0.0


class PilotInput:
    """The RC channels the autopilot sees and the stick demand of LOITER/ALT_HOLD.

    Parameters
    ----------
    params : sitl.autopilot.Params
    """

    def __init__(self, params):
        self.params = params
        self.receiver_present = False
        self.rc_fail = 0  # SIM_RC_FAIL
        self.override = [0] * 18  # 0: not overridden
        self.override_t: float | None = None
        self._v_cmd = [0.0, 0.0]
        self._moving = False  # LOITER: sticks deflected or still braking
        self._active = False  # the last demand was not None

    # -- the receiver and overrides
    def set_rc_fail(self, mode: int) -> None:
        """SIM_RC_FAIL: 0 none, 1 no pulses, 2 neutral with the throttle at 950 us."""
        self.rc_fail = int(mode)
        if mode:
            self.receiver_present = True

    def _pv(self, name: str, default: float) -> float:
        return self.params.values.get(name, default)

    def overrides_active(self, t: float) -> bool:
        timeout = self._pv("RC_OVERRIDE_TIME", 3.0)
        if self.override_t is None or timeout == 0:
            return False
        return timeout < 0 or t - self.override_t <= timeout

    def receiver_pwm(self) -> list[int] | None:
        """The receiver's channels 1..16 (us), or None without a receiver or its pulses (SIM_RC_FAIL 1)."""
        if not self.receiver_present or self.rc_fail == 1:
            return None
        ch = [RC_TRIM] * N_CHANNELS
        if self.rc_fail == 2:
            ch[int(self._pv("RCMAP_THROTTLE", 3)) - 1] = 950
        return ch

    def channels(self, t: float) -> list[int] | None:
        """Channels 1..16 the autopilot reads (us; 0 = no value): receiver, then active overrides; None if none."""
        rx = self.receiver_pwm()
        active = self.overrides_active(t)
        if rx is None and not active:
            return None
        ch = list(rx) if rx is not None else [0] * N_CHANNELS
        if active:
            for i in range(N_CHANNELS):
                if self.override[i]:
                    ch[i] = self.override[i]
        return ch

    def rc_failed(self, t: float) -> bool:
        """The receiver is present but sends no pulses (SIM_RC_FAIL 1) and no override stands in (FS_THR_*)."""
        return self.receiver_present and self.rc_fail == 1 and not self.overrides_active(t)

    def throttle_pwm(self, t: float) -> int:
        """The throttle channel (us), 0 without input: FS_THR_VALUE is compared with it."""
        ch = self.channels(t)
        return ch[int(self._pv("RCMAP_THROTTLE", 3)) - 1] if ch else 0

    def radio_failsafe(self, t: float) -> bool:
        """No input from a receiver that was there, or the throttle below FS_THR_VALUE (FS_THR_ENABLE on)."""
        ch = self.channels(t)
        if not self.receiver_present and ch is None:
            return False  # never had RC: ArduCopter raises no radio failsafe
        if ch is None:
            return True
        thr = ch[int(self._pv("RCMAP_THROTTLE", 3)) - 1]
        return bool(self._pv("FS_THR_ENABLE", 1)) and 0 < thr < self._pv("FS_THR_VALUE", 975)

    # -- stick laws
    def takeoff(self, ap) -> bool:
        """Armed on the ground in LOITER/ALT_HOLD: True when the throttle asks to climb (pilot take-off)."""
        t = ap.t
        ch = self.channels(t)
        if ch is None or self.radio_failsafe(t):
            return False
        thr = ch[int(self._pv("RCMAP_THROTTLE", 3)) - 1]
        return bool(thr) and climb_rate(throttle_control_in(thr), 1.0, 1.0, self._pv("THR_DZ", 100)) > 0.0

    def demand(self, ap, dt: float) -> PilotDemand | None:
        """The stick demand for ``ap`` in LOITER or ALT_HOLD this tick (``dt`` s), None when hands off."""
        t = ap.t
        ch = self.channels(t)
        if ch is None or self.radio_failsafe(t):  # no pilot input: sticks centred (LOITER still brakes)
            if not (self._active or self._moving):
                return None
            ch = [RC_TRIM] * N_CHANNELS
        pv = self._pv

        def get(name, d):
            return ch[int(pv(name, d)) - 1] or RC_TRIM
        roll, pitch, yaw = _stick(get("RCMAP_ROLL", 1)), _stick(get("RCMAP_PITCH", 2)), _stick(get("RCMAP_YAW", 4))
        thr_pwm = ch[int(pv("RCMAP_THROTTLE", 3)) - 1]
        up = pv("PILOT_SPEED_UP", 250) / 100.0
        dn = (pv("PILOT_SPEED_DN", 0) or pv("PILOT_SPEED_UP", 250)) / 100.0
        climb = climb_rate(throttle_control_in(thr_pwm), up, dn, pv("THR_DZ", 100)) if thr_pwm else 0.0
        n = math.hypot(roll, pitch)
        if n > 1.0:  # circular stick limit
            roll, pitch = roll / n, pitch / n
        lean = vel = None
        if ap.mode == "ALT_HOLD":
            if roll or pitch:
                amax = math.radians(pv("ANGLE_MAX", 3000) / 100.0)
                lean = (roll * amax, pitch * amax)
        else:  # LOITER
            vel = self._loiter_velocity(ap, roll, pitch, dt)
        yaw_rate = math.radians(yaw * pv("PILOT_Y_RATE", 202.5)) if yaw else None
        d = PilotDemand(lean=lean, vel_ne=vel, climb=climb if climb else None, yaw_rate=yaw_rate)
        if d == PilotDemand():
            if not self._active:
                return None
            self._active = False
            return d
        self._active = True
        return d

    def _loiter_velocity(self, ap, roll: float, pitch: float, dt: float):
        pv = self._pv
        v = self._v_cmd
        if roll or pitch:
            if not self._moving:  # start from the vehicle's own velocity
                v[0], v[1] = ap.vel[0], ap.vel[1]
            self._moving = True
            yaw = ap._psi()
            vmax = pv("LOIT_SPEED", 1250) / 100.0
            fwd, right = -pitch * vmax, roll * vmax  # pitch below trim (negative) flies forward
            tx = fwd * math.cos(yaw) - right * math.sin(yaw)
            ty = fwd * math.sin(yaw) + right * math.cos(yaw)
            acc = pv("LOIT_ACC_MAX", 500) / 100.0
        elif self._moving:
            tx = ty = 0.0
            acc = pv("LOIT_BRK_ACCEL", 250) / 100.0
        else:
            return None
        dx, dy = tx - v[0], ty - v[1]
        dn = math.hypot(dx, dy)
        step = acc * dt
        if dn > step:
            dx, dy = dx * step / dn, dy * step / dn
        v[0] += dx
        v[1] += dy
        if not (roll or pitch) and math.hypot(v[0], v[1]) < 1e-3 and math.hypot(ap.vel[0], ap.vel[1]) < 0.3:
            self._moving = False  # stopped: hold here
            return None
        return (v[0], v[1])


def _sysid_gcs(params) -> float:
    v = params.values
    return v.get("MAV_GCS_SYSID", v.get("SYSID_MYGCS", 255))


def _gcs_seen(autopilot, msg) -> None:
    """GCS_MAVLINK refreshes the GCS failsafe timer (sysid_myggcs_seen) on these from SYSID_MYGCS too."""
    failsafe = getattr(autopilot, "failsafe", None)
    if failsafe is not None:
        failsafe.gcs_seen(msg.get_srcSystem())


def on_rc_channels_override(autopilot, msg, t: float) -> None:
    """RC_CHANNELS_OVERRIDE from a ground station: set the overridden channels (sim time ``t``, s)."""
    pilot = autopilot.pilot
    if msg.get_srcSystem() != _sysid_gcs(autopilot.params):
        return
    _gcs_seen(autopilot, msg)  # handle_rc_channels_override: counts as the GCS's heartbeat
    if pilot is None:
        return
    for i in range(18):
        v = getattr(msg, f"chan{i + 1}_raw", UINT16_MAX)
        if i < 8:
            if v == 0:
                pilot.override[i] = 0
            elif v != UINT16_MAX:
                pilot.override[i] = int(v)
        elif v == UINT16_MAX - 1:
            pilot.override[i] = 0
        elif v not in (0, UINT16_MAX):
            pilot.override[i] = int(v)
    pilot.override_t = t


def on_manual_control(autopilot, msg, t: float) -> None:
    """MANUAL_CONTROL from a ground station: x/y/r -1000..1000, z 0..1000 onto the mapped channels."""
    pilot = autopilot.pilot
    p = autopilot.params
    own = p.values.get("MAV_SYSID", p.values.get("SYSID_THISMAV", 1))
    if msg.get_srcSystem() != _sysid_gcs(p) or msg.target != own:
        return
    _gcs_seen(autopilot, msg)  # handle_manual_control: "a manual control message is considered to be a 'heartbeat'"
    if pilot is None:
        return
    span = RC_MAX - RC_MIN

    def put(name, default, value, lo, hi, reverse=False):
        if value == INT16_MAX:
            return
        value = max(lo, min(hi, -value if reverse else value))
        pilot.override[int(p.values.get(name, default)) - 1] = int(round(RC_MIN + span * (value - lo) / (hi - lo)))

    put("RCMAP_ROLL", 1, msg.y, -1000, 1000)
    put("RCMAP_PITCH", 2, msg.x, -1000, 1000, reverse=True)
    put("RCMAP_THROTTLE", 3, msg.z, 0, 1000)
    put("RCMAP_YAW", 4, msg.r, -1000, 1000)
    pilot.override_t = t


HANDLERS = {"RC_CHANNELS_OVERRIDE": on_rc_channels_override, "MANUAL_CONTROL": on_manual_control}
