"""Bounded commands (issue #16): every COMMAND_LONG/INT is ACKed, ArduCopter 4.6's checks of DO_REPOSITION,
SET_POSITION_TARGET_*, NAV_TAKEOFF and DO_CHANGE_SPEED, the fence and the harness's reach limits, client caps."""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest

from sitl import command_bounds as cb
from sitl.ardupilot.relay import TcpRelay
from sitl.mavlink_transport import MAX_TCP_CLIENTS
from sitl.sensors import SensorConfig
from sitl.vehicle import SitlVehicle

from .helpers import HOME, LockstepClient, mavutil

M = mavutil.mavlink
NAN, INF = float("nan"), float("inf")
ACCEPTED, DENIED, FAILED, UNSUPPORTED = (M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_DENIED, M.MAV_RESULT_FAILED,
                                         M.MAV_RESULT_UNSUPPORTED)
REL_INT = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
ALT = 10.0


@pytest.fixture(scope="module")
def flying():
    """A vehicle hovering 10 m above home in GUIDED, and its lockstep ground station."""
    v = SitlVehicle(HOME, np.random.default_rng(7), tcp_port=0, sensors=SensorConfig(fix_time_s=1.0, ekf_ready_s=2.0))
    c = LockstepClient(v)
    c.run(3.0)
    # outside GUIDED first: DO_REPOSITION whose flags are NaN or inf is DENIED with an ACK (it got none before)
    assert v.autopilot.mode != "GUIDED"
    assert c.command(M.MAV_CMD_DO_REPOSITION, -1, NAN, 0, 0, HOME[0], HOME[1], ALT).result == DENIED
    assert int_command(c, M.MAV_CMD_DO_REPOSITION, -1, INF, 0, 0, *latlon_int(0, 0), ALT).result == DENIED
    assert c.command(M.MAV_CMD_DO_SET_MODE, 1, 4).result == ACCEPTED
    assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ACCEPTED
    assert c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, ALT).result == ACCEPTED
    c.run(10.0)
    assert -v.truth().position_ned[2] == pytest.approx(ALT, abs=0.6)
    yield v, c
    c.close()
    v.close()


def int_command(c, cmd, p1, p2, p3, p4, x, y, z, frame=REL_INT):
    c.mav.command_int_send(1, 1, frame, cmd, 0, 0, p1, p2, p3, p4, x, y, z)
    return c.wait_type("COMMAND_ACK", 3.0, lambda m: m.command == cmd)


def latlon_int(north_m, east_m, vehicle=None):
    lat = HOME[0] + north_m / 111_195.0
    lon = HOME[1] + east_m / (111_195.0 * math.cos(math.radians(HOME[0])))
    return int(round(lat * 1e7)), int(round(lon * 1e7))


def target(v):
    return list(v.autopilot.tgt_pos)


def test_reposition_bad_locations_are_denied_out_of_reach_failed(flying):
    v, c = flying
    before = target(v)
    x, y = latlon_int(20, 0)
    cases = [
        ((-1, 0, 0, 0, x, y, 1e30), DENIED),  # altitude beyond what ArduCopter's Location holds
        ((-1, 0, 0, 0, x, y, NAN), DENIED),
        ((-1, 0, 0, 0, x, y, INF), DENIED),
        ((-1, 0, 0, 0, 0, 0, ALT), DENIED),  # lat/lon 0,0: Location::sanitize
        ((-1, 0, 0, 0, 950_000_000, y, ALT), DENIED),  # latitude 95°
        ((-1, 0, 0, 0, x, y, 0.0), DENIED),  # relative altitude 0: sanitize
        ((-1, 0, 0, 0, -int(HOME[0] * 1e7), int((HOME[1] - 180) * 1e7), ALT), FAILED),  # the antipode, 20,000 km
        ((-1, 0, 0, 0, *latlon_int(11_000, 0), ALT), FAILED),  # beyond the 10 km reach
        ((-1, 0, 0, 0, x, y, 1500.0), FAILED),  # above the 1000 m ceiling
    ]
    for (p1, p2, p3, p4, xx, yy, z), expected in cases:
        ack = int_command(c, M.MAV_CMD_DO_REPOSITION, p1, p2, p3, p4, xx, yy, z)
        assert ack is not None and ack.result == expected, (xx, yy, z, ack)
    # COMMAND_LONG too (ArduCopter converts it to COMMAND_INT)
    assert c.command(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, 0, HOME[0], HOME[1], 1e30).result == DENIED
    assert c.command(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, 0, -HOME[0], HOME[1] - 180, ALT).result == FAILED
    assert c.command(M.MAV_CMD_DO_REPOSITION, -1, 0, 0, 0, 1e30, HOME[1], ALT).result == DENIED
    assert any(m.get_type() == "STATUSTEXT" and "km from home" in m.text for m in c.log)
    assert target(v) == before  # nothing of it was flown
    c.run(1.0)
    assert -v.truth().position_ned[2] == pytest.approx(ALT, abs=0.6)
    # a target within reach is flown
    assert int_command(c, M.MAV_CMD_DO_REPOSITION, -1, 0, 0, 0, x, y, ALT).result == ACCEPTED
    assert target(v)[0] == pytest.approx(20.0, abs=0.5)


def test_the_fence_bounds_reposition_as_arducopter(flying):
    v, c = flying
    p = v.autopilot.params
    for name, value in (("FENCE_RADIUS", 100.0), ("FENCE_ALT_MAX", 30.0), ("FENCE_ENABLE", 1)):
        assert p.set(name, value)[0]
    try:
        assert int_command(c, M.MAV_CMD_DO_REPOSITION, -1, 0, 0, 0, *latlon_int(150, 0), ALT).result == FAILED
        assert int_command(c, M.MAV_CMD_DO_REPOSITION, -1, 0, 0, 0, *latlon_int(30, 0), 40.0).result == FAILED
        assert int_command(c, M.MAV_CMD_DO_REPOSITION, -1, 0, 0, 0, *latlon_int(30, 0), ALT).result == ACCEPTED
    finally:
        assert p.set("FENCE_ENABLE", 0)[0]


def test_position_targets_out_of_bounds_are_ignored_invalid_ones_hold(flying):
    v, c = flying
    ap = v.autopilot
    pos_only = 0b110111111000
    assert int_command(c, M.MAV_CMD_DO_REPOSITION, -1, 0, 0, 0, *latlon_int(0, 30), ALT).result == ACCEPTED
    goal = target(v)
    # beyond the reach (20,000 km, 11 km, 1500 m up): ignored, the vehicle keeps flying to its goal
    c.mav.set_position_target_global_int_send(0, 1, 1, REL_INT, pos_only, -int(HOME[0] * 1e7),
                                              int((HOME[1] - 180) * 1e7), ALT, 0, 0, 0, 0, 0, 0, 0, 0)
    c.mav.set_position_target_global_int_send(0, 1, 1, REL_INT, pos_only, *latlon_int(11_000, 0), ALT,
                                              0, 0, 0, 0, 0, 0, 0, 0)
    c.mav.set_position_target_global_int_send(0, 1, 1, REL_INT, pos_only, *latlon_int(0, 0), 1500.0,
                                              0, 0, 0, 0, 0, 0, 0, 0)
    c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, pos_only, 1e6, 0, -ALT,
                                             0, 0, 0, 0, 0, 0, 0, 0)
    c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, pos_only, 0, 0, -1e30,
                                             0, 0, 0, 0, 0, 0, 0, 0)
    c.step(0.1)
    assert target(v) == goal
    # not valid (altitude 1e30, NaN, velocity 10 km/s): the vehicle holds where it is
    for send in (
        lambda: c.mav.set_position_target_global_int_send(0, 1, 1, REL_INT, pos_only, *latlon_int(0, 0), 1e30,
                                                          0, 0, 0, 0, 0, 0, 0, 0),
        lambda: c.mav.set_position_target_global_int_send(0, 1, 1, REL_INT, pos_only, *latlon_int(0, 0), NAN,
                                                          0, 0, 0, 0, 0, 0, 0, 0),
        lambda: c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111000111, 0, 0, 0,
                                                         1e4, 0, 0, 0, 0, 0, 0, 0),
        lambda: c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, pos_only, NAN, 0, -ALT,
                                                         0, 0, 0, 0, 0, 0, 0, 0),
    ):
        assert int_command(c, M.MAV_CMD_DO_REPOSITION, -1, 0, 0, 0, *latlon_int(0, 30), ALT).result == ACCEPTED
        c.run(1.0)
        send()
        c.step(0.1)
        here = list(ap.pos)
        assert math.dist(target(v), here) < 1.0 and math.dist(target(v), goal) > 3.0
    c.run(2.0)
    assert -v.truth().position_ned[2] == pytest.approx(ALT, abs=1.0)


def test_speed_takeoff_unknown_commands_and_a_failing_handler_are_acked(flying, monkeypatch):
    v, c = flying
    cases = [
        ((M.MAV_CMD_DO_CHANGE_SPEED, 1, INF), DENIED),
        ((M.MAV_CMD_DO_CHANGE_SPEED, 1, NAN), DENIED),
        ((M.MAV_CMD_DO_CHANGE_SPEED, 1, -1), FAILED),  # handle_MAV_CMD_DO_CHANGE_SPEED: speed ≤ 0
        ((M.MAV_CMD_DO_CHANGE_SPEED, 1, 1e30), DENIED),
        ((M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1e30), DENIED),
        ((M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, INF), DENIED),
        ((31999,), UNSUPPORTED),
    ]
    for (cmd, *params), expected in cases:
        ack = c.command(cmd, *params)
        assert ack is not None and ack.result == expected, (cmd, params, ack)
    assert int_command(c, 31999, 0, 0, 0, 0, 0, 0, 0).result == UNSUPPORTED
    # COMMAND_INT takeoff in another frame than relative altitude: DENIED (ArduCopter)
    assert int_command(c, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 20.0, frame=M.MAV_FRAME_GLOBAL).result == DENIED

    def broken(*a, **k):
        raise RuntimeError("boom")

    monkeypatch.setattr(v.autopilot, "set_mode", broken)
    ack = c.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    assert ack is not None and ack.result == FAILED


def test_bounds_helpers():
    assert cb.int32_of(NAN) == cb.int32_of(INF) == cb.int32_of(1e30) == -(2**31)
    assert cb.int32_of(-1.9) == -1 and cb.int32_of(3.0) & 1
    assert cb.distance_m(HOME[0], HOME[1], -HOME[0], HOME[1] - 180) == pytest.approx(2.0015e7, rel=1e-3)
    assert not cb.valid_alt(1e30) and cb.valid_alt(-80_000.0)
    assert not cb.sane_vector((0, 0, 1001)) and cb.sane_vector((0, -1000, 0))


def test_tcp_clients_beyond_the_cap_are_refused():
    v = SitlVehicle(HOME, np.random.default_rng(3), tcp_port=0)
    try:
        addr = v.addresses["tcp"]
        socks = []
        for k in range(MAX_TCP_CLIENTS + 3):  # one at a time: the vehicle accepts as it steps
            socks.append(socket.create_connection(addr, timeout=5))
            v.advance_to(0.05 * (k + 1))
        for k in range(10):
            v.advance_to(1.0 + 0.2 * k)
        got = []
        for s in socks:
            s.settimeout(0.5)
            try:
                got.append(s.recv(4096))
            except (TimeoutError, ConnectionResetError):
                got.append(None)
        assert all(g for g in got[:MAX_TCP_CLIENTS])  # the first ones get the vehicle's heartbeats
        assert all(g in (b"", None) for g in got[MAX_TCP_CLIENTS:])  # the rest were closed
        assert sum(tr.stats.get("refused", 0) for tr in v.endpoint.transports) == 3
        for s in socks:
            s.close()
    finally:
        v.close()


def test_the_arducopter_relay_caps_its_clients():
    upstream = socket.socket()
    upstream.bind(("127.0.0.1", 0))
    upstream.listen(16)
    relay = TcpRelay(0, lambda: socket.create_connection(upstream.getsockname()), max_clients=2)
    try:
        a, b = (socket.create_connection(relay.address) for _ in range(2))
        ua, _ = upstream.accept()
        ub, _ = upstream.accept()
        c = socket.create_connection(relay.address)
        c.settimeout(2.0)
        assert c.recv(16) == b""  # closed at once
        assert relay.refused == 1
        a.close()
        deadline = time.time() + 3
        while relay.sessions > 1 and time.time() < deadline:
            time.sleep(0.05)
        d = socket.create_connection(relay.address)  # room again
        ud, _ = upstream.accept()
        d.sendall(b"hello")
        ud.settimeout(2.0)
        assert ud.recv(16) == b"hello"
        for s in (b, c, d, ua, ub, ud):
            s.close()
    finally:
        relay.close()
        upstream.close()


def _upload(c, items, legacy=False):
    """Upload ``items`` (MISSION_ITEM_INT field tuples from ``frame``; item 0 is home) as a ground station does;
    the MISSION_ACK that ends it and the STATUSTEXTs sent meanwhile."""
    c.inbox.clear()
    c.mav.mission_count_send(1, 1, len(items), M.MAV_MISSION_TYPE_MISSION)
    texts = []
    while True:
        m = c.wait(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK", "STATUSTEXT"), 3.0)
        assert m is not None, "no answer to the upload"
        if m.get_type() == "STATUSTEXT":
            texts.append(m.text)
        elif m.get_type() == "MISSION_ACK":
            return m.type, texts
        else:
            frame, cmd, p1, p2, p3, p4, x, y, z = items[m.seq]
            if legacy:
                c.mav.mission_item_send(1, 1, m.seq, frame, cmd, 0, 1, p1, p2, p3, p4, x, y, z)
            else:
                c.mav.mission_item_int_send(1, 1, m.seq, frame, cmd, 0, 1, p1, p2, p3, p4, x, y, z)


def test_mission_upload_is_checked_as_arducopter_and_held_to_the_reach():
    """AP_Mission::mavlink_int_to_mission_cmd (sanity_check_params, check_lat/lng, LOCATION_ALT_MAX_M) at upload, and
    the harness's reach, which DO_REPOSITION already had; the mission stored before a refused upload stays."""
    v = SitlVehicle(HOME, np.random.default_rng(3), tcp_port=0)
    c = LockstepClient(v)
    try:
        c.run(1.0)
        home = (0, 0, 0, 0, 0, 0, *latlon_int(0, 0), HOME[2])
        wp = lambda n, e, z, frame=6, p=(0, 0, 0, 0): (frame, 16, *p, *latlon_int(n, e), z)  # noqa: E731
        good = [home, wp(100, 0, 20), wp(0, 0, 30, p=(0, 0, 0, NAN)), (6, 178, 1, 5, -1, 0, 0, 0, NAN)]
        assert _upload(c, good) == (M.MAV_MISSION_ACCEPTED, [])
        stored = list(v.autopilot.mission)
        far_lat = int(round((HOME[0] - 90) * 1e7))  # ~15,000 km south: ArduCopter without a fence would fly it
        cases = [
            ([home, (6, 16, 0, 0, 0, 0, far_lat, 0, 20)], M.MAV_MISSION_INVALID_PARAM5_X, "km from home > 10 km"),
            ([home, wp(12_000, 0, 20)], M.MAV_MISSION_INVALID_PARAM5_X, "item 12 km from home > 10 km"),
            ([home, wp(0, 0, 1500)], M.MAV_MISSION_INVALID_PARAM7, "item 1500 m above home > 1000 m"),
            ([home, wp(0, 0, 1120 + 20, frame=0)], M.MAV_MISSION_INVALID_PARAM7, "1020 m above home"),  # AMSL frame
            ([home, wp(0, 0, 1e30)], M.MAV_MISSION_INVALID_PARAM7, None),  # ≥ 83 km: ArduCopter's own
            ([home, wp(0, 0, NAN)], M.MAV_MISSION_INVALID_PARAM7, None),
            ([home, wp(0, 0, 20, p=(NAN, 0, 0, 0))], M.MAV_MISSION_INVALID_PARAM1, None),
            ([home, wp(0, 0, 20, p=(0, 0, INF, 0))], M.MAV_MISSION_INVALID_PARAM3, None),
            ([home, wp(0, 0, 20, p=(0, 0, 0, INF))], M.MAV_MISSION_INVALID_PARAM4, None),
            ([home, (6, 178, 1, NAN, -1, 0, 0, 0, 0)], M.MAV_MISSION_INVALID_PARAM2, None),  # DO_*: no NaN
            ([home, (6, 16, 0, 0, 0, 0, 0, 1_800_000_001, 20)], M.MAV_MISSION_INVALID_PARAM6_Y, None),
        ]
        for items, code, text in cases:
            got, texts = _upload(c, items)
            assert got == code, (items[1], got)
            assert (text is None and not texts) or (text is not None and any(text in t for t in texts)), texts
            assert v.autopilot.mission == stored
        # MISSION_ITEM (float degrees): NaN latitude is INT32_MIN after ArduPilot's cast: INVALID_PARAM5_X, an ACK
        assert _upload(c, [(6, 16, 0, 0, 0, 0, HOME[0], HOME[1], 0), (6, 16, 0, 0, 0, 0, NAN, HOME[1], 20)],
                       legacy=True)[0] == M.MAV_MISSION_INVALID_PARAM5_X
        # the fence is not checked at upload (ArduCopter: a breach in flight); lat/lon 0/0 is "here"
        assert v.autopilot.params.set("FENCE_RADIUS", 300.0)[0] and v.autopilot.params.set("FENCE_ENABLE", 1)[0]
        assert _upload(c, [home, wp(2000, 0, 20), (6, 16, 0, 0, 0, 0, 0, 0, 20)])[0] == M.MAV_MISSION_ACCEPTED
        # a larger reach set on the endpoint takes 12 km
        v.endpoint.max_target_distance_m = 20_000.0
        assert _upload(c, [home, wp(12_000, 0, 20)])[0] == M.MAV_MISSION_ACCEPTED
    finally:
        c.close()
        v.close()
