"""MAVLink routing between the vehicle's links, as ArduPilot's ``MAVLink_routing`` does it.

Reference: ArduPilot ``libraries/GCS_MAVLink/MAVLink_routing.cpp`` (``check_and_forward``, ``learn_route``,
``handle_heartbeat``). Every message received on a link teaches the router that its sender (sysid, compid) lives
behind that link. A message is then

* forwarded to no one when it is RADIO_STATUS (a radio's own report), and handled locally;
* a HEARTBEAT: forwarded to every other link except those where that very (sysid, compid) lives, and handled
  locally (it feeds the GCS failsafe);
* targeted at this vehicle (target_system = ours, target_component = ours): handled locally only;
* broadcast or untargeted (no target fields, or target_system 0): forwarded to every other link (mavlink-router's
  rule; ArduPilot forwards to links with a learned route only) and handled locally;
* targeted at another component or system: forwarded to the links where the target was seen — for our own
  system, where (sysid, compid) was seen, or every link of that system when the component is 0; for another
  system, every link where that system was seen, whatever the component — and handled locally when it is ours
  (target_system ours or 0, target_component ours or 0).

One deliberate difference: ArduPilot also handles locally a message for its own system and an unknown component
nobody routes (no route learned). Here such a message is dropped, as the endpoint always did: a command for the
companion computer (compid 191) while it is away must not arm the vehicle.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

MSG_ID_HEARTBEAT = 0
MSG_ID_RADIO_STATUS = 109
MAX_ROUTES = 64  # ArduPilot: MAVLINK_MAX_ROUTES 20; links here come and go, so routes of a closed link are forgotten


@dataclass
class Route:
    """A sender seen behind a link: (sysid, compid) → link, with the MAV_TYPE of its first HEARTBEAT (0 until)."""

    sysid: int
    compid: int
    link: Any
    mavtype: int = 0


def targets(msg) -> tuple[int, int]:
    """(target_system, target_component) of a pymavlink message; −1 where the message has no such field."""
    ts = getattr(msg, "target_system", -1)
    tc = getattr(msg, "target_component", -1)
    return (ts if isinstance(ts, int) else -1), (tc if isinstance(tc, int) else -1)


class Router:
    """The routing table and the forwarding rule of one vehicle (``sysid``, ``compid``; see the module text).

    Parameters
    ----------
    sysid : callable returning the vehicle's system id (it may change with its parameter)
    compid : the autopilot's component id (MAV_COMP_ID_AUTOPILOT1 = 1)
    """

    def __init__(self, sysid, compid: int = 1):
        self._sysid = sysid
        self.compid = compid
        self.routes: list[Route] = []
        self.table_full = 0

    def learn(self, link, msg) -> None:
        """Remember that ``msg``'s sender lives behind ``link`` (ArduPilot's ``learn_route``)."""
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        if sysid == 0 or (sysid == self._sysid() and compid == self.compid):
            return
        for r in self.routes:
            if r.sysid == sysid and r.compid == compid and r.link is link:
                if r.mavtype == 0 and msg.get_msgId() == MSG_ID_HEARTBEAT:
                    r.mavtype = msg.type
                return
        if len(self.routes) >= MAX_ROUTES:
            self.table_full += 1
            return
        mavtype = msg.type if msg.get_msgId() == MSG_ID_HEARTBEAT else 0
        self.routes.append(Route(sysid, compid, link, mavtype))

    def forget(self, link) -> None:
        """Drop every route through ``link`` (it closed)."""
        self.routes = [r for r in self.routes if r.link is not link]

    def seen(self, sysid: int, compid: int) -> list:
        """Links where (sysid, compid) was seen, in learning order."""
        return [r.link for r in self.routes if r.sysid == sysid and r.compid == compid]

    def route(self, in_link, msg, links: list) -> tuple[list, bool]:
        """Learn from ``msg`` (received on ``in_link``) and decide: (links to forward it to, handle it locally)."""
        self.learn(in_link, msg)
        mid = msg.get_msgId()
        if mid == MSG_ID_RADIO_STATUS:
            return [], True
        if mid == MSG_ID_HEARTBEAT:
            src = (msg.get_srcSystem(), msg.get_srcComponent())
            homes = {id(r.link) for r in self.routes if (r.sysid, r.compid) == src}
            return [lk for lk in links if lk is not in_link and id(lk) not in homes], True
        ts, tc = targets(msg)
        mine = self._sysid()
        bcast_sys = ts in (0, -1)
        bcast_comp = tc in (0, -1)
        match_sys = bcast_sys or ts == mine
        local = match_sys and (bcast_comp or tc == self.compid)
        if local and not bcast_sys and not bcast_comp:
            return [], True  # for us alone
        if bcast_sys:
            return [lk for lk in links if lk is not in_link], local
        out, ids = [], set()
        for r in self.routes:
            if r.sysid == ts and (bcast_comp or r.compid == tc or not match_sys):
                if r.link is not in_link and id(r.link) not in ids:
                    ids.add(id(r.link))
                    out.append(r.link)
        return out, local
