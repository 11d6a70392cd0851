"""The mission protocol of the SITL vehicle (MAVLink mission microservice, as ArduCopter serves it).

Upload (MISSION_COUNT → MISSION_REQUEST_INT per item, retried after 1 s of sim time, cancelled after 5 tries →
MISSION_ACK), download (MISSION_REQUEST_LIST → MISSION_COUNT → MISSION_ITEM_INT; item 0 is home), clear, set
current (MISSION_CURRENT to every link), MISSION_ITEM_REACHED from the autopilot's events. Each uploaded item is
checked as ArduCopter 4.6 checks it, plus the harness's reach (:func:`sitl.command_bounds.mission_item_refusal`). Only
MAV_MISSION_TYPE_MISSION is stored; fences and rally points are answered UNSUPPORTED. ``MissionProtocol`` is a mixin
of :class:`sitl.mavlink_endpoint.MavlinkEndpoint`.
"""

from __future__ import annotations

from . import command_bounds as cb
from .autopilot import MissionItem
from .mavlink_messages import M


class MissionProtocol:
    """MISSION_* handlers (mixin; needs ``self.ap``, ``self.t``, ``self._send``, ``self._text``,
    ``self._broadcast``)."""

    mission_upload: dict | None = None

    def _mission_upload_tick(self, t: float) -> None:
        """Retry the item request of a stalled upload after 1 s; give up after 5 tries (OPERATION_CANCELLED)."""
        up = self.mission_upload
        if up and t - up["t"] > 1.0:
            if up["tries"] >= 5:
                self._send(up["link"], up["link"].mav.mission_ack_encode(up["sys"], up["comp"],
                                                                          M.MAV_MISSION_OPERATION_CANCELLED,
                                                                          up["type"]))
                self.mission_upload = None
            else:
                up["tries"] += 1
                self._request_item(up)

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
        # MISSION_ITEM's float degrees become degE7 as ArduPilot's (int32_t) cast makes them (NaN: INT32_MIN)
        x, y = (cb.int32_of(msg.x * 1e7), cb.int32_of(msg.y * 1e7)) if scale_ints else (msg.x, msg.y)
        refusal = cb.mission_item_refusal(msg.command, msg.frame, (msg.param1, msg.param2, msg.param3, msg.param4),
                                          x, y, msg.z, self.ap.home, reach=msg.seq > 0,
                                          max_distance_m=self.max_target_distance_m, max_alt_m=self.max_target_alt_m)
        err = refusal[0] if refusal else None
        if err is None and msg.frame not in (0, 2, 3, 5, 6, 10, 11):
            err = M.MAV_MISSION_UNSUPPORTED_FRAME
        if refusal and refusal[1]:
            self._text(link, 4, refusal[1])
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
