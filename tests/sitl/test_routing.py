"""MAVLink routing (ArduPilot's MAVLink_routing semantics) and link roles, unit and over real sockets."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from sitl.mavlink_routing import MAX_ROUTES, Router
from sitl.mavlink_transport import LinkError, parse_link_url
from sitl.vehicle import SitlVehicle

from .helpers import HOME, mavutil

M = mavutil.mavlink


class FakeLink:
    def __init__(self, name):
        self.name = name

    def __repr__(self):
        return self.name


def msg(build, sysid, compid):
    """A pymavlink message as the endpoint receives it (encoded by (sysid, compid), parsed back)."""
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    raw = build(mav).pack(mav)
    return M.MAVLink(None).parse_buffer(raw)[0]


def hb(mav, kind=M.MAV_TYPE_GCS):
    return mav.heartbeat_encode(kind, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)


def cmd(ts, tc):
    return lambda mav: mav.command_long_encode(ts, tc, M.MAV_CMD_REQUEST_MESSAGE, 0, 0, 0, 0, 0, 0, 0, 0)


@pytest.fixture
def net():
    """The vehicle's router with an onboard link (1/191 behind it), two ground stations (255/190 and 254/190) and
    a link to another vehicle (42/1)."""
    r = Router(lambda: 1)
    onboard, gcs_a, gcs_b, other = (FakeLink(n) for n in ("onboard", "gcs_a", "gcs_b", "other"))
    links = [onboard, gcs_a, gcs_b, other]
    r.route(onboard, msg(lambda m: hb(m, M.MAV_TYPE_ONBOARD_CONTROLLER), 1, 191), links)
    r.route(gcs_a, msg(hb, 255, 190), links)
    r.route(gcs_b, msg(hb, 254, 190), links)
    r.route(other, msg(lambda m: hb(m, M.MAV_TYPE_QUADROTOR), 42, 1), links)
    return r, links


def test_routes_are_learned_from_every_message(net):
    r, (onboard, gcs_a, gcs_b, other) = net
    assert r.seen(1, 191) == [onboard] and r.seen(255, 190) == [gcs_a] and r.seen(42, 1) == [other]
    assert r.routes[0].mavtype == M.MAV_TYPE_ONBOARD_CONTROLLER
    # the same sender on a second link is a second route; the vehicle itself (1/1) is never learned
    r.route(gcs_b, msg(lambda m: m.statustext_encode(6, b"hi"), 255, 190), [])
    r.route(gcs_a, msg(hb, 1, 1), [])
    assert r.seen(255, 190) == [gcs_a, gcs_b] and r.seen(1, 1) == []
    r.forget(gcs_b)
    assert r.seen(255, 190) == [gcs_a] and r.seen(254, 190) == []


def test_heartbeats_go_everywhere_but_home(net):
    r, links = net
    onboard, gcs_a, gcs_b, other = links
    fwd, local = r.route(onboard, msg(lambda m: hb(m, M.MAV_TYPE_ONBOARD_CONTROLLER), 1, 191), links)
    assert fwd == [gcs_a, gcs_b, other] and local  # local: a GCS heartbeat feeds the failsafe
    r.route(gcs_b, msg(hb, 255, 190), links)  # 255/190 now lives behind gcs_a and gcs_b
    fwd, _ = r.route(gcs_a, msg(hb, 255, 190), links)
    assert fwd == [onboard, other]


def test_broadcast_and_untargeted_reach_every_other_link(net):
    r, links = net
    onboard, gcs_a, gcs_b, other = links
    fwd, local = r.route(onboard, msg(lambda m: m.statustext_encode(6, b"mission: scan"), 1, 191), links)
    assert fwd == [gcs_a, gcs_b, other] and local
    fwd, local = r.route(gcs_a, msg(cmd(0, 0), 255, 190), links)  # target_system 0: everyone, us too
    assert fwd == [onboard, gcs_b, other] and local


def test_targeted_messages_go_only_where_the_target_was_seen(net):
    r, links = net
    onboard, gcs_a, gcs_b, other = links
    # for the vehicle itself: handled, forwarded nowhere
    assert r.route(gcs_a, msg(cmd(1, 1), 255, 190), links) == ([], True)
    # for the onboard computer: to its link only, not handled by the autopilot
    assert r.route(gcs_a, msg(cmd(1, 191), 255, 190), links) == ([onboard], False)
    # onboard's answer to ground station A reaches A only
    ack = msg(lambda m: m.command_ack_encode(M.MAV_CMD_REQUEST_MESSAGE, 0, 0, 0, 255, 190), 1, 191)
    assert r.route(onboard, ack, links) == ([gcs_a], False)
    # our system, any component: handled and given to every component of ours (the onboard link)
    assert r.route(gcs_a, msg(cmd(1, 0), 255, 190), links) == ([onboard], True)
    # another system: every link where it was seen, whatever the component asked for
    assert r.route(gcs_a, msg(cmd(42, 7), 255, 190), links) == ([other], False)
    # nobody we know: dropped (ArduPilot would handle (1, 77) itself; see sitl.mavlink_routing)
    assert r.route(gcs_a, msg(cmd(1, 77), 255, 190), links) == ([], False)
    assert r.route(gcs_a, msg(cmd(9, 1), 255, 190), links) == ([], False)
    # never back onto the link it came from
    assert r.route(onboard, msg(cmd(1, 191), 1, 191), links) == ([], False)


def test_radio_status_is_not_forwarded_and_the_table_is_bounded(net):
    r, links = net
    radio = msg(lambda m: m.radio_status_encode(200, 190, 100, 3, 4, 0, 0), 51, 68)
    assert r.route(links[1], radio, links) == ([], True)
    for s in range(2, 2 + 2 * MAX_ROUTES):
        r.route(links[1], msg(hb, s, 190), links)
    assert len(r.routes) == MAX_ROUTES and r.table_full > 0


def test_link_urls():
    assert str(parse_link_url("tcpin:127.0.0.1:5760")) == "tcpin:127.0.0.1:5760"
    assert parse_link_url("udp:localhost:14550").loopback and not parse_link_url("udpin:0.0.0.0:14550").loopback
    assert parse_link_url("none") is None
    for bad in ("udpout:127.0.0.1:14550", "tcp:127.0.0.1", "udp:127.0.0.1:0", "tcpin:127.0.0.1:70000", "5760"):
        with pytest.raises(ValueError, match="expected tcpin:HOST:PORT|port 0"):
            parse_link_url(bad)


# ------------------------------------------------------------------------------------------------------------
# over sockets: an onboard computer and two ground stations on one vehicle


def _connect(url, sysid, compid):
    return mavutil.mavlink_connection(url, source_system=sysid, source_component=compid, dialect="ardupilotmega",
                                      autoreconnect=False)


def _pump(v, conns, seconds, dt=0.1, beats=()):
    """Step ``v`` for ``seconds``; every whole sim second the connections in ``beats`` send their heartbeat (GCS or
    ONBOARD_CONTROLLER by their compid, as a ground station and the onboard computer do)."""
    got = {id(c): [] for c in conns}
    end = v.time + seconds
    while v.time < end - 1e-9:
        if abs(v.time - round(v.time)) < dt / 2:
            for c in beats:
                kind = M.MAV_TYPE_ONBOARD_CONTROLLER if c.mav.srcComponent == 191 else M.MAV_TYPE_GCS
                c.mav.heartbeat_send(kind, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        v.advance_to(v.time + dt)
        time.sleep(0.002)  # loopback delivery of what was forwarded
        for c in conns:
            while (m := c.recv_match(blocking=False)) is not None:
                if m.get_type() != "BAD_DATA":
                    got[id(c)].append(m)
    return [got[id(c)] for c in conns]


@pytest.fixture
def routed():
    v = SitlVehicle(HOME, np.random.default_rng(5), tcp_port=None,
                    links=[("tcpin:127.0.0.1:0", "onboard"), ("tcpin:127.0.0.1:0", "gcs"),
                           ("udpin:127.0.0.1:0", "gcs")])
    (_, r1, a1), (_, r2, a2), (_, r3, a3) = v.endpoint.link_addresses
    assert (r1, r2, r3) == ("onboard", "gcs", "gcs") and a1[1] != 0 and a2[1] != a1[1]
    onboard = _connect(f"tcp:127.0.0.1:{a1[1]}", 1, 191)
    gcs_tcp = _connect(f"tcp:127.0.0.1:{a2[1]}", 255, 190)
    gcs_udp = _connect(f"udpout:127.0.0.1:{a3[1]}", 254, 190)
    conns = (onboard, gcs_tcp, gcs_udp)
    try:
        yield v, conns, _pump(v, conns, 2.5, beats=conns)
    finally:
        for c in conns:
            c.close()
        v.close()


def test_onboard_computer_reaches_every_ground_station_and_back(routed):
    v, (onboard, gcs_tcp, gcs_udp), first = routed
    for got in first[1:]:
        srcs = {(m.get_srcSystem(), m.get_srcComponent()) for m in got if m.get_type() == "HEARTBEAT"}
        assert {(1, 1), (1, 191)} <= srcs  # the vehicle's own heartbeat and the onboard computer's
    assert (255, 190) in {(m.get_srcSystem(), m.get_srcComponent()) for m in first[0]}
    # onboard's STATUSTEXT (untargeted) reaches both; a GCS's command for compid 191 reaches onboard only
    onboard.mav.statustext_send(6, b"lawn: scanning")
    gcs_tcp.mav.command_long_send(1, 191, M.MAV_CMD_USER_1, 0, 7, 0, 0, 0, 0, 0, 0)
    gcs_udp.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0,
                                  0, 0)
    on, tcp, udp = _pump(v, (onboard, gcs_tcp, gcs_udp), 0.5)
    assert [m.param1 for m in on if m.get_type() == "COMMAND_LONG"] == [7.0]  # only the one for 191
    assert not any(m.get_type() == "COMMAND_ACK" and m.command == M.MAV_CMD_USER_1 for m in tcp)  # not the vehicle's
    for got in (tcp, udp):
        assert any(m.get_type() == "STATUSTEXT" and m.text == "lawn: scanning" for m in got)
    acks = [m for m in udp if m.get_type() == "COMMAND_ACK"]
    assert acks and acks[0].get_srcComponent() == 1 and any(m.get_type() == "AUTOPILOT_VERSION" for m in udp)
    assert not any(m.get_type() == "AUTOPILOT_VERSION" for m in on + tcp)  # a reply goes to the asker only
    # onboard's ACK to the TCP ground station goes there only
    onboard.mav.command_ack_send(M.MAV_CMD_USER_1, 0, 0, 0, 255, 190)
    on, tcp, udp = _pump(v, (onboard, gcs_tcp, gcs_udp), 0.3)
    assert [m.get_srcComponent() for m in tcp if m.get_type() == "COMMAND_ACK"] == [191]
    assert not [m for m in udp if m.get_type() == "COMMAND_ACK"]
    assert v.endpoint.stats["forwarded"] > 0


def test_a_link_role_down_drops_everything_both_ways(routed):
    v, (onboard, gcs_tcp, gcs_udp), _ = routed
    ep = v.endpoint
    ep.set_link_down("gcs", True)
    assert ep.link_down("gcs") and not ep.link_down("onboard")
    gcs_tcp.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    onboard.mav.statustext_send(6, b"unheard")
    on, tcp, udp = _pump(v, (onboard, gcs_tcp, gcs_udp), 2.0)
    assert tcp == [] and udp == [] and not v.autopilot.armed  # nothing out, nothing in
    assert on and ep.dropped["gcs"]["out"] > 0 and ep.dropped["gcs"]["in"] > 0 and ep.dropped["onboard"] == {
        "in": 0, "out": 0}
    ep.set_link_down("gcs", False)
    _, tcp, _ = _pump(v, (onboard, gcs_tcp, gcs_udp), 1.5)
    assert any(m.get_type() == "HEARTBEAT" for m in tcp)
    assert [(r, d) for _, r, d in ep.link_events] == [("gcs", True), ("gcs", False)]
    with pytest.raises(ValueError, match="role"):
        ep.set_link_down("telem3", True)


def test_a_scheduled_outage_follows_sim_time():
    v = SitlVehicle(HOME, np.random.default_rng(5), tcp_port=None, links=[("tcpin:127.0.0.1:0", "onboard")])
    try:
        v.endpoint.schedule_link_down("onboard", 2.0, 1.5)
        c = _connect(f"tcp:127.0.0.1:{v.endpoint.link_addresses[0][2][1]}", 1, 191)
        heard = []
        for k in range(60):
            if k % 5 == 0:
                c.mav.heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            heard += [(v.time, m.get_type()) for m in sum(_pump(v, [c], 0.1), [])]
        beats = [round(t) for t, kind in heard if kind == "HEARTBEAT"]  # the vehicle's, sent each whole second
        assert beats == [0, 1, 4, 5, 6]  # those of 2 s and 3 s fell into [2.0, 3.5)
        assert not [t for t, _ in heard if 2.05 < t < 3.45]
        assert [(round(t, 2), d) for t, _, d in v.endpoint.link_events] == [(2.0, True), (3.5, False)]
        assert v.endpoint.dropped["onboard"]["in"] > 0  # the heartbeats sent at 2.0, 2.5, 3.0 s
        c.close()
    finally:
        v.close()


def test_a_port_in_use_is_a_clear_error():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    port = s.getsockname()[1]
    try:
        with pytest.raises(LinkError, match=rf"tcpin:127.0.0.1:{port}: 127.0.0.1:{port} is already in use"):
            SitlVehicle(HOME, np.random.default_rng(5), tcp_port=None, links=[(f"tcpin:127.0.0.1:{port}", "gcs")])
    finally:
        s.close()


def test_a_tcp_link_connects_out_and_again_after_its_server_went_away():
    """``tcp:HOST:PORT``: the vehicle connects to a ground station's server (pymavlink ``tcpin:``), retrying in the
    background while nobody listens, and again after the server went away; the clock never waits for it."""
    free = socket.socket()
    free.bind(("127.0.0.1", 0))
    port = free.getsockname()[1]
    free.close()
    v = SitlVehicle(HOME, np.random.default_rng(5), tcp_port=None, links=[(f"tcp:127.0.0.1:{port}", "gcs")])
    try:
        w0 = time.monotonic()
        t = 0.0
        for _ in range(20):  # nobody listens: each step returns at once
            t += 0.1
            v.advance_to(t)
        assert time.monotonic() - w0 < 2.0 and v.endpoint.links == []
        for round_ in range(2):
            server = mavutil.mavlink_connection(f"tcpin:127.0.0.1:{port}", source_system=255, source_component=190,
                                                dialect="ardupilotmega")
            hb = None
            deadline = time.monotonic() + 10
            while hb is None and time.monotonic() < deadline:
                t += 0.1
                v.advance_to(t)
                time.sleep(0.05)
                hb = server.recv_match(type="HEARTBEAT", blocking=False)
            assert hb is not None and hb.get_srcSystem() == 1, f"round {round_}: no heartbeat over tcp:"
            server.close()
            for _ in range(10):  # the vehicle notices the loss on its next send or read
                t += 0.1
                v.advance_to(t)
                time.sleep(0.02)
        assert v.endpoint.transports[0].connects == 2
    finally:
        v.close()
