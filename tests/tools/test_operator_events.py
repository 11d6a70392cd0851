"""Every operator action from a ground station is on the run's event stream (design.md, "Rehearsal"): in
world.mcap's /events and in summary.json's timeline, as ``operator`` events from source ``gcs``.

A pymavlink client on a ground-station link of a World commands what an operator does — LOITER, a "fly here", a
parameter, sticks, a pause to the onboard computer — while the world steps in lockstep; the events must name each
action with its detail, and a burst of RC overrides must be one ``sticks`` action.
"""

from __future__ import annotations

import socket

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as M

from sitl.operator_actions import describe
from tools import scenario as sc
from tools import world, worldlog


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ground_station_actions_become_operator_events(tmp_path):
    port = _free_port()
    w = world.World(sc.load("ci_smoke"), tmp_path / "world.mcap", gcs=[f"tcpin:127.0.0.1:{port}"])
    got = []
    w.events.subscribe(lambda ev: got.append(ev), inline=True)
    gcs = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255, source_component=190)
    try:
        w.timeline.advance_to(1.0)
        gcs.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        gcs.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5)  # LOITER
        gcs.mav.command_long_send(1, 191, M.MAV_CMD_DO_PAUSE_CONTINUE, 0, 1, 0, 0, 0, 0, 0, 0)
        gcs.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0,
                                 0, 454642000, 91900000, 25.0)
        gcs.mav.param_set_send(1, 1, b"WPNAV_SPEED", 800.0, M.MAV_PARAM_TYPE_REAL32)
        gcs.mav.request_data_stream_send(1, 1, 0, 4, 1)  # not an operator action
        for _ in range(20):
            gcs.mav.rc_channels_override_send(1, 1, 1500, 1600, 1500, 1500, 0, 0, 0, 0)
        w.timeline.advance_to(3.0)
    finally:
        gcs.close()
        w.close()
    ops = [(e.name, e.detail) for e in got if e.kind == "operator"]
    names = [n for n, _ in ops]
    assert names == ["set_mode", "resume", "reposition", "param_set", "sticks"], ops
    d = dict(ops)
    assert d["set_mode"]["mode"] == "LOITER" and d["set_mode"]["sysid"] == 255
    assert d["resume"]["target_component"] == 191
    assert abs(d["reposition"]["lat"] - 45.4642) < 1e-6 and d["reposition"]["alt"] == 25.0
    assert d["param_set"] == {**d["param_set"], "name": "WPNAV_SPEED", "value": 800.0}
    assert all(e.source == "gcs" for e in got if e.kind == "operator")
    logged = [m for _, _, m in worldlog.iter_topic(tmp_path / "world.mcap", "/events") if m["kind"] == "operator"]
    assert [m["name"] for m in logged] == names


def test_sim_parameters_and_requests_are_no_operator_actions():
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)

    def msg(m):
        return mav.decode(bytearray(m.pack(mav)))

    assert describe(msg(mav.param_set_encode(1, 1, b"SIM_WIND_SPD", 5.0, 9))) is None  # a fault: its own event
    assert describe(msg(mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0))) is None
    assert describe(msg(mav.heartbeat_encode(6, 8, 0, 0, 0))) is None
    assert describe(msg(mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0))) \
        == ("disarm", {"target_component": 1, "force": True})
    rtl = describe(msg(mav.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)))
    assert rtl[0] == "set_mode" and rtl[1]["mode"] == "RTL"
