"""Commands and guidance input of the SITL vehicle: COMMAND_LONG/INT, SET_MODE, REQUEST_DATA_STREAM,
SET_POSITION_TARGET_*, TIMESYNC — answered as ArduCopter answers them (GCS_Common.cpp, GCS_Mavlink.cpp).

``CommandHandlers`` is a mixin of :class:`sitl.mavlink_endpoint.MavlinkEndpoint` (it needs ``self.ap``, ``self.t``,
``self._send``, ``self._text``, ``self._builders`` and the ``_msg_*`` builders). Every COMMAND_LONG / COMMAND_INT is
answered with exactly one COMMAND_ACK (ACCEPTED / DENIED / FAILED / UNSUPPORTED), even when its handler fails
(FAILED); a NaN or infinite parameter is DENIED (but DO_REPOSITION's "unchanged" speed, flags and yaw).
SET_POSITION_TARGET_* are not ACKed (as ArduPilot); one that is not valid (a bad frame, latitude, altitude or
velocity) makes the vehicle hold where it is, as ArduCopter's ``mode_guided.init(true)``; one beyond the fence or
the harness's reach (:mod:`sitl.command_bounds`) is ignored. DO_REPOSITION follows ArduCopter 4.6's
``handle_command_int_do_reposition``: outside GUIDED without the change-mode flag DENIED, a bad location DENIED, a
destination beyond the fence or the reach limits FAILED.
"""

from __future__ import annotations

import logging
import math

from . import command_bounds as cb
from .autopilot import ACCEPTED, DENIED, FAILED, MODE_NAMES, UNSUPPORTED
from .mavlink_messages import GROUP_BY_STREAM_ID, STREAM_GROUPS, M

log = logging.getLogger("sitl.mavlink")

# SET_POSITION_TARGET type_mask bits (MAVLINK_SET_POS_TYPE_MASK_*)
_POS_IGNORE, _VEL_IGNORE, _ACC_IGNORE = 0b111, 0b111000, 0b111000000
_FORCE_SET, _YAW_IGNORE, _YAW_RATE_IGNORE = 512, 1024, 2048
_GLOBAL_FRAMES = (M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
                  M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT)
_AMSL_FRAMES = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT)


class CommandHandlers:
    """COMMAND_LONG / COMMAND_INT, SET_MODE, stream requests, position targets, TIMESYNC (mixin).

    ``max_target_distance_m`` / ``max_target_alt_m``: the harness's reach limits (m from home, m above home) for
    every position target and reposition (:mod:`sitl.command_bounds`)."""

    max_target_distance_m = cb.MAX_TARGET_DISTANCE_M
    max_target_alt_m = cb.MAX_TARGET_ALT_M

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

    def _on_command_long(self, link, msg):
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(link, msg, msg.command, p, None, M.MAV_FRAME_GLOBAL_RELATIVE_ALT)

    def _on_command_int(self, link, msg):
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        self._command(link, msg, msg.command, p, (msg.x, msg.y, msg.z), msg.frame)

    def _command(self, link, msg, cmd, p, ints, frame):
        """Run one command and send its single COMMAND_ACK, then any reply message it asks for."""
        try:
            res, text, reply = self._run_command(link, cmd, p, ints, frame)
        except Exception as exc:  # noqa: BLE001 - a command that breaks its handler is FAILED, never unanswered
            log.warning("command %d %r failed: %s: %s", cmd, p, type(exc).__name__, exc)
            res, text, reply = FAILED, f"Command {cmd}: {type(exc).__name__}", None
        self._ack(link, msg, cmd, res, text)
        if reply is not None:
            self._send(link, reply)

    def _refusal(self, home_distance_m: float, alt_above_home_m: float) -> str | None:
        return cb.target_refusal(self.ap.params, home_distance_m, alt_above_home_m,
                                 max_distance_m=self.max_target_distance_m, max_alt_m=self.max_target_alt_m)

    def _run_command(self, link, cmd, p, ints, frame):
        """(MAV_RESULT, STATUSTEXT or None, message to send after the ACK or None) of one command."""
        ap = self.ap
        # NaN means "unchanged" for DO_REPOSITION's speed, flags and yaw; everywhere else NaN or inf is refused
        checked = p[4:] if cmd == M.MAV_CMD_DO_REPOSITION else p
        if not all(math.isfinite(x) for x in checked):
            return DENIED, None, None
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
            if frame != M.MAV_FRAME_GLOBAL_RELATIVE_ALT:
                res = DENIED  # handle_MAV_CMD_NAV_TAKEOFF: altitude above home only
            elif p[6] > self.max_target_alt_m:
                res, text = DENIED, f"Takeoff: {p[6]:.4g} m is above the harness's {self.max_target_alt_m:g} m ceiling"
            else:
                res, text = ap.takeoff(p[6])
        elif cmd == M.MAV_CMD_NAV_LAND:
            res, text = ap.set_mode("LAND") if ap.armed else (FAILED, None)
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            res, text = ap.set_mode("RTL") if ap.armed else (FAILED, None)
        elif cmd == M.MAV_CMD_DO_CHANGE_SPEED:
            # handle_MAV_CMD_DO_CHANGE_SPEED: a speed ≤ 0 is FAILED; the harness's 0.2…20 m/s range DENIED
            res, text = ap.change_speed(p[1]) if p[1] > 0 else (FAILED, None)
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
                return ACCEPTED, None, b(self, link)
        elif cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return ACCEPTED, None, self._msg_autopilot_version(link)
        elif cmd == M.MAV_CMD_GET_HOME_POSITION:
            if ap.home_set:
                return ACCEPTED, None, self._msg_home_position(link)
            res = FAILED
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
        return res, text, None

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
        """DO_REPOSITION as ArduCopter 4.6's ``handle_command_int_do_reposition``; speed (param1) and yaw (param4)
        are applied when given (beyond ArduCopter 4.6, which ignores them)."""
        ap = self.ap
        change_mode = cb.int32_of(p[1]) & 1 == 1  # MAV_DO_REPOSITION_FLAGS_CHANGE_MODE; NaN: (int32_t)NaN, unset
        if ap.mode != "GUIDED" and not change_mode:
            return DENIED, None
        if ints is None:  # COMMAND_LONG: ArduCopter converts it to COMMAND_INT (degE7 in int32, frame relative)
            lat, lon, alt, frame = cb.int32_of(p[4] * 1e7) / 1e7, cb.int32_of(p[5] * 1e7) / 1e7, p[6], \
                M.MAV_FRAME_GLOBAL_RELATIVE_ALT
        else:
            lat, lon, alt = ints[0] / 1e7, ints[1] / 1e7, float(ints[2])
        if not cb.valid_latlon(lat, lon) or not cb.valid_alt(alt) or frame not in _GLOBAL_FRAMES:
            return DENIED, None
        if (lat, lon) == (0, 0) or (frame not in _AMSL_FRAMES and cb.int32_of(alt * 100) == 0):
            return DENIED, None  # Location::sanitize would replace them with the current position: not loaded
        rel = alt - ap.home[2] if frame in _AMSL_FRAMES else alt
        why = self._refusal(cb.distance_m(ap.home[0], ap.home[1], lat, lon), rel)
        if why is not None:
            return FAILED, f"Reposition: {why}"
        if ap.mode != "GUIDED":
            res, text = ap.set_mode("GUIDED")
            if res != ACCEPTED:
                return FAILED, text
        n, e, d = ap.ned_of(lat, lon, rel)
        if math.isfinite(p[0]) and p[0] > 0:
            ap.change_speed(p[0])
        yaw = math.radians(p[3]) if math.isfinite(p[3]) and p[3] != 0 else None
        res, text = ap.goto(n, e, d, yaw)
        return (FAILED if res != ACCEPTED else res), text

    def _guided_stop(self):
        """ArduCopter's ``mode_guided.init(true)`` for a target that is not valid: hold the current position."""
        ap = self.ap
        if ap.mode == "GUIDED" and ap.armed and not ap.landed:
            ap.goto(ap.pos[0], ap.pos[1], ap.pos[2])

    def _on_set_position_target_local_ned(self, link, msg):
        ap = self.ap
        m = msg.type_mask
        if ap.mode != "GUIDED" or (m & _FORCE_SET and not m & _ACC_IGNORE):
            return
        if msg.coordinate_frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED,
                                        M.MAV_FRAME_BODY_OFFSET_NED):
            return self._guided_stop()
        pos, vel = not m & _POS_IGNORE, not m & _VEL_IGNORE
        if (pos and not all(math.isfinite(v) for v in (msg.x, msg.y, msg.z))) or \
                (vel and not cb.sane_vector((msg.vx, msg.vy, msg.vz))) or \
                (not m & _YAW_IGNORE and not math.isfinite(msg.yaw)) or \
                (not m & _YAW_RATE_IGNORE and not math.isfinite(msg.yaw_rate)):
            return self._guided_stop()
        yaw = None if m & _YAW_IGNORE else msg.yaw
        body = msg.coordinate_frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)
        if pos:
            x, y, z = msg.x, msg.y, msg.z
            if body:
                c, s = math.cos(ap._psi()), math.sin(ap._psi())
                x, y = c * x - s * y, s * x + c * y
            if msg.coordinate_frame != M.MAV_FRAME_LOCAL_NED:
                x, y, z = x + ap.pos[0], y + ap.pos[1], z + ap.pos[2]
            if self._refusal(math.hypot(x, y), -z) is None:  # beyond the fence or the reach: ignored
                ap.goto(x, y, z, yaw)
        elif vel:
            vx, vy, vz = msg.vx, msg.vy, msg.vz
            if body:
                c, s = math.cos(ap._psi()), math.sin(ap._psi())
                vx, vy = c * vx - s * vy, s * vx + c * vy
            ap.set_velocity(vx, vy, vz, None if m & _YAW_RATE_IGNORE else msg.yaw_rate)

    def _on_set_position_target_global_int(self, link, msg):
        ap = self.ap
        m = msg.type_mask
        if ap.mode != "GUIDED" or (m & _FORCE_SET and not m & _ACC_IGNORE):
            return
        pos, vel = not m & _POS_IGNORE, not m & _VEL_IGNORE
        lat, lon = msg.lat_int / 1e7, msg.lon_int / 1e7
        if (pos and (not cb.valid_latlon(lat, lon) or msg.coordinate_frame not in _GLOBAL_FRAMES
                     or not cb.valid_alt(msg.alt))) or \
                (vel and not cb.sane_vector((msg.vx, msg.vy, msg.vz))) or \
                (not m & _YAW_IGNORE and not math.isfinite(msg.yaw)) or \
                (not m & _YAW_RATE_IGNORE and not math.isfinite(msg.yaw_rate)):
            return self._guided_stop()  # (an altitude beyond ±83 km: ArduCopter's int32 cm would overflow)
        yaw = None if m & _YAW_IGNORE else msg.yaw
        if pos:
            rel = msg.alt - ap.home[2] if msg.coordinate_frame in _AMSL_FRAMES else msg.alt
            if self._refusal(cb.distance_m(ap.home[0], ap.home[1], lat, lon), rel) is None:
                ap.goto(*ap.ned_of(lat, lon, rel), yaw)
        elif vel:
            ap.set_velocity(msg.vx, msg.vy, msg.vz, None if m & _YAW_RATE_IGNORE else msg.yaw_rate)

    def _on_timesync(self, link, msg):
        if msg.tc1 == 0:
            self._send(link, link.mav.timesync_encode(int(self.t * 1e9), msg.ts1))
