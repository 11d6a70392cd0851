"""Commands and guidance input of the SITL vehicle: COMMAND_LONG/INT, SET_MODE, REQUEST_DATA_STREAM,
SET_POSITION_TARGET_*, TIMESYNC — answered as ArduCopter answers them (GCS_Common.cpp, GCS_Mavlink.cpp).

``CommandHandlers`` is a mixin of :class:`sitl.mavlink_endpoint.MavlinkEndpoint` (it needs ``self.ap``, ``self.t``,
``self._send``, ``self._text``, ``self._builders`` and the ``_msg_*`` builders). Every command is answered with
COMMAND_ACK (ACCEPTED / DENIED / FAILED / UNSUPPORTED); a NaN parameter is DENIED (but DO_REPOSITION's "unchanged"
speed and yaw); SET_POSITION_TARGET_* are not ACKed (as ArduPilot).
"""

from __future__ import annotations

import math

from .autopilot import ACCEPTED, DENIED, FAILED, MODE_NAMES, UNSUPPORTED
from .mavlink_messages import GROUP_BY_STREAM_ID, STREAM_GROUPS, M


class CommandHandlers:
    """COMMAND_LONG / COMMAND_INT, SET_MODE, stream requests, position targets, TIMESYNC (mixin)."""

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
