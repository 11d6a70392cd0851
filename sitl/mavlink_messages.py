"""The vehicle's MAVLink messages (pymavlink ``ardupilotmega``), built from the autopilot's state at sim time.

``MessageBuilders`` is a mixin of :class:`sitl.mavlink_endpoint.MavlinkEndpoint`: every ``_msg_*(link)`` returns one
message encoded with ``link.mav`` (its own sequence numbers) or None when there is nothing to report yet;
``_builders`` maps MAVLink message ids to them (streams, MAV_CMD_REQUEST_MESSAGE). Field scaling follows ArduPilot's
GCS_Common.cpp; ``STREAM_GROUPS`` are ArduCopter's stream groups (GCS_Mavlink.cpp). Timestamps are simulation time
(``self.t``, s): ``time_boot_ms`` = sim time, SYSTEM_TIME = a fixed epoch plus sim time.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from .autopilot import MODES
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
BANNER = (f"{RELEASE} (lawn-hil SITL)", "JSBSim F450 lawn-hil", "Frame: QUAD/X")

UINT16_MAX = 65535


class MessageBuilders:
    """The message builders (mixin; needs ``self.ap``: the Autopilot, ``self.t``: sim time s,
    ``self.epoch_unix_s``)."""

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
        ch = self.ap.pilot.channels(self.t)  # the receiver and overrides (sitl/pilot_input.py)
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


def _i16(v: float) -> int:
    return max(-32768, min(32767, int(round(v))))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi
