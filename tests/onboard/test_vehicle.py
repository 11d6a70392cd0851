"""The MAVLink port against the scripted ArduCopter-like peer: streams, interpolation, ACKs, retries, timeouts."""

from __future__ import annotations

import socket

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from onboard.mission_config import MissionConfig
from onboard.vehicle import Vehicle
from tests.onboard.test_flight_peer import GUIDED, ScriptedCopter, mission_dict


def _turns(v, c, n, dt=0.2):
    for _ in range(n):
        c.drain_input()
        c.advance(dt)
        v.poll()
        v.service(v.time_s)


@pytest.fixture
def pair():
    c = ScriptedCopter(ekf_ready_s=1.0)
    v = Vehicle(c.url, MissionConfig.from_dict(mission_dict()))
    yield v, c
    v.close()
    c.close()


def test_streams_are_requested_and_state_follows(pair):
    v, c = pair
    _turns(v, c, 10)
    assert v.target_system == 1 and v.heartbeat_seen and v.mode == "STABILIZE" and not v.armed
    assert c.streams[mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT] == pytest.approx(0.1)  # 10 Hz asked
    assert v.position_ready and v.fix_type == 3 and v.battery_pct is not None
    assert v.time_s == pytest.approx(c.t, abs=0.11)
    assert v.enu[:2] == pytest.approx(tuple(c.pos[:2]), abs=0.05)


def test_position_at_interpolates_the_history(pair):
    v, c = pair
    _turns(v, c, 10)
    c.mode, c.armed, c.t_armed = GUIDED, True, c.t
    c.pos[2] = 10.0
    c.target = np.array([40.0, 0.0, 10.0])
    truth = []
    for _ in range(80):
        c.drain_input()
        c.advance(0.05)
        truth.append((c.t, c.pos.copy()))
        v.poll()
    h = v.history()
    checked = 0
    for t, p in truth[10:-2]:
        if t > h[-1, 0]:
            continue
        q = v.position_at(t)  # between (or on) 10 Hz samples: straight-line flight, so exact to the cm
        assert q is not None and np.hypot(q[0] - p[0], q[1] - p[1]) < 0.03 and abs(q[2] - p[2]) < 0.01
        checked += 1
    assert checked > 40
    t_last = h[-1, 0]
    ahead = v.position_at(t_last + 0.3)  # extrapolated along the reported velocity
    assert ahead[0] == pytest.approx(h[-1, 1] + 0.3 * h[-1, 4], abs=1e-9) and abs(h[-1, 4]) > 1.0
    assert v.position_at(t_last + 5.0) is None and v.position_at(-1.0) is None
    arr = v.positions_at(np.array([truth[5][0] - 0.05, t_last + 5.0]))
    assert np.isfinite(arr[0]).all() and np.isnan(arr[1]).all()


def test_lost_commands_are_retried_then_time_out(pair):
    v, c = pair
    _turns(v, c, 10)
    c.refuse = 2
    c.set_mode(GUIDED)
    st = v.arm(now=v.time_s)
    _turns(v, c, 25)  # 5 s: timeout 1.5 s → the third attempt gets through
    assert st.status == "accepted" and st.attempts == 3 and c.armed
    c.refuse = 100
    st2 = v.change_speed(3.0, now=v.time_s)
    _turns(v, c, 60)
    assert st2.status == "timeout" and st2.attempts == 6  # 1 + command_retries
    assert c.speed == 5.0


def test_refusals_are_reported_and_other_systems_ignored(pair):
    v, c = pair
    _turns(v, c, 5)
    st = v.arm(now=v.time_s)  # not GUIDED: the peer denies
    _turns(v, c, 2)
    assert st.status == "denied" and not v.armed
    # a ground station on the same link (sysid 255) must not be taken for the vehicle
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    m = mav.MAVLink(None, srcSystem=255, srcComponent=190)
    port = v.conn.port.getsockname()[1]
    gcs.sendto(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 9, 4, 3).pack(m),
               ("127.0.0.1", port))  # fmt: skip
    gcs.close()
    _turns(v, c, 2)
    assert v.custom_mode == 0 and v.target_system == 1
