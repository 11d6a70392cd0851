"""The MAVLink endpoint seen by pymavlink: streams, message intervals, parameters, missions, transports."""

import math
import socket

import numpy as np
import pytest

from sitl.autopilot import PARAM_SPECS
from sitl.sensors import SensorConfig
from sitl.vehicle import SitlVehicle

from .helpers import HOME, LockstepClient, mavutil

M = mavutil.mavlink


@pytest.fixture
def vehicle():
    v = SitlVehicle(HOME, np.random.default_rng(7), tcp_port=0, sensors=SensorConfig(fix_time_s=1.0,
                                                                                     ekf_ready_s=3.0))
    yield v
    v.close()


@pytest.fixture
def client(vehicle):
    c = LockstepClient(vehicle)
    yield c
    c.close()


def count(msgs, mtype):
    return sum(1 for m in msgs if m.get_type() == mtype)


def test_only_heartbeat_until_asked_then_stream_groups(client, vehicle):
    msgs = client.run(5.0)
    types = {m.get_type() for m in msgs}
    assert types <= {"HEARTBEAT", "STATUSTEXT", "HOME_POSITION"}
    hb = [m for m in msgs if m.get_type() == "HEARTBEAT"]
    assert 4 <= len(hb) <= 6
    assert hb[-1].type == M.MAV_TYPE_QUADROTOR and hb[-1].autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb[-1].get_srcSystem() == 1 and hb[-1].get_srcComponent() == 1
    assert not hb[-1].base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb[-1].system_status == M.MAV_STATE_STANDBY
    client.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_POSITION, 5, 1)
    client.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_EXTENDED_STATUS, 2, 1)
    client.step()
    msgs = client.run(10.0)
    assert count(msgs, "GLOBAL_POSITION_INT") == pytest.approx(50, abs=2)
    assert count(msgs, "LOCAL_POSITION_NED") == pytest.approx(50, abs=2)
    assert count(msgs, "SYS_STATUS") == pytest.approx(20, abs=2)
    assert count(msgs, "GPS_RAW_INT") == pytest.approx(20, abs=2)
    assert count(msgs, "ATTITUDE") == 0
    gp = [m for m in msgs if m.get_type() == "GLOBAL_POSITION_INT"][-1]
    assert abs(gp.time_boot_ms / 1000.0 - vehicle.time) < 0.25  # timestamps are simulation time
    assert gp.lat / 1e7 == pytest.approx(HOME[0], abs=2e-5) and abs(gp.relative_alt) < 1500
    gps = [m for m in msgs if m.get_type() == "GPS_RAW_INT"][-1]
    assert gps.fix_type == 3 and gps.satellites_visible >= 10 and gps.eph < 200
    client.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_POSITION, 0, 0)
    client.step()
    assert count(client.run(3.0), "GLOBAL_POSITION_INT") == 0


def test_message_interval_set_get_and_disable(client):
    ack = client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 50_000)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    msgs = client.run(5.0)
    assert count(msgs, "ATTITUDE") == pytest.approx(100, abs=3)
    client.mav.command_long_send(1, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_ATTITUDE, 0, 0, 0, 0,
                                 0, 0)
    mi = client.wait_type("MESSAGE_INTERVAL")
    assert mi.message_id == M.MAVLINK_MSG_ID_ATTITUDE and mi.interval_us == 50_000
    assert client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1).result == 0
    client.step()
    assert count(client.run(2.0), "ATTITUDE") == 0
    assert client.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000).result == M.MAV_RESULT_UNSUPPORTED
    ack = client.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    av = client.wait_type("AUTOPILOT_VERSION")
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT


def test_parameter_protocol(client):
    client.mav.param_request_list_send(1, 1)
    got = {}
    for m in client.run(3.0):
        if m.get_type() == "PARAM_VALUE":
            got[m.param_id] = m
    from sitl.pilot_input import PILOT_EXTRA_SPECS
    from sitl.sim_params import SIM_PARAM_SPECS

    # ArduCopter's table, then SITL's SIM_* and the pilot-input extras (as arducopter SITL lists SIM_* too)
    every = {**PARAM_SPECS, **SIM_PARAM_SPECS, **PILOT_EXTRA_SPECS}
    assert set(got) == set(every) and all(m.param_count == len(every) for m in got.values())
    assert got["WPNAV_SPEED"].param_value == 1000  # ArduCopter 4.6's default, cm/s
    assert got["WPNAV_SPEED"].param_type == M.MAV_PARAM_TYPE_REAL32
    assert got["RTL_ALT"].param_type == M.MAV_PARAM_TYPE_INT32
    client.mav.param_set_send(1, 1, b"WPNAV_SPEED", 350.0, M.MAV_PARAM_TYPE_REAL32)
    pv = client.wait_type("PARAM_VALUE", cond=lambda m: m.param_id == "WPNAV_SPEED")
    assert pv.param_value == 350.0
    client.mav.param_request_read_send(1, 1, b"WPNAV_SPEED", -1)
    assert client.wait_type("PARAM_VALUE").param_value == 350.0
    idx = list(PARAM_SPECS).index("RTL_ALT")
    client.mav.param_request_read_send(1, 1, b"", idx)
    pv = client.wait_type("PARAM_VALUE")
    assert pv.param_id == "RTL_ALT" and pv.param_index == idx
    client.mav.param_set_send(1, 1, b"WPNAV_SPEED", 1e7, M.MAV_PARAM_TYPE_REAL32)  # out of range: kept
    msgs = client.run(0.5)
    assert [m.param_value for m in msgs if m.get_type() == "PARAM_VALUE"] == [350.0]
    assert any(m.get_type() == "STATUSTEXT" and "out of range" in m.text for m in msgs)
    # stream-rate parameters drive the streams (MAV1_ is 4.7's name for SR0_, accepted as an alias)
    client.mav.param_set_send(1, 1, b"MAV1_EXTRA1", 10.0, M.MAV_PARAM_TYPE_INT16)
    client.step()
    assert count(client.run(3.0), "ATTITUDE") == pytest.approx(30, abs=2)


def _upload(client, items):
    client.mav.mission_count_send(1, 1, len(items), M.MAV_MISSION_TYPE_MISSION)
    while True:
        m = client.wait(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"), 3.0)
        assert m is not None
        if m.get_type() == "MISSION_ACK":
            return m
        client.mav.send(items[m.seq])


def test_mission_upload_download_and_auto_flight(client, vehicle):
    ap = vehicle.autopilot
    client.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_ALL, 2, 1)
    client.run(4.0)

    def item(seq, cmd, dn=0.0, de=0.0, alt=15.0, p1=0.0):
        lat, lon, _ = ap.global_of(dn, de, 0.0)
        return M.MAVLink_mission_item_int_message(1, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, 0, 1, p1, 0,
                                                  0, 0, int(round(lat * 1e7)), int(round(lon * 1e7)), alt,
                                                  M.MAV_MISSION_TYPE_MISSION)

    items = [item(0, M.MAV_CMD_NAV_WAYPOINT, alt=0), item(1, M.MAV_CMD_NAV_TAKEOFF),
             item(2, M.MAV_CMD_NAV_WAYPOINT, 30, 0), item(3, M.MAV_CMD_NAV_WAYPOINT, 30, 30),
             item(4, M.MAV_CMD_NAV_RETURN_TO_LAUNCH)]
    ack = _upload(client, items)
    assert ack.type == M.MAV_MISSION_ACCEPTED
    # download
    client.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
    mc = client.wait_type("MISSION_COUNT")
    assert mc.count == 5
    client.mav.mission_request_int_send(1, 1, 3, M.MAV_MISSION_TYPE_MISSION)
    it = client.wait_type("MISSION_ITEM_INT")
    assert it.seq == 3 and it.x == items[3].x and it.y == items[3].y and it.z == 15.0
    # fly it
    client.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
    assert client.wait_type("COMMAND_ACK").result == 0
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
    client.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3)
    reached, currents, armed_seen = [], set(), False
    for _ in range(1500):
        for m in client.step(0.1):
            if m.get_type() == "MISSION_ITEM_REACHED":
                reached.append(m.seq)
            elif m.get_type() == "MISSION_CURRENT":
                currents.add(m.seq)
            elif m.get_type() == "HEARTBEAT":
                armed_seen |= bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
                assert m.custom_mode == 3
        if armed_seen and not ap.armed:
            break
    assert reached == [1, 2, 3, 4]
    assert {1, 2, 3, 4} <= currents
    tr = vehicle.truth()
    assert not tr.armed and tr.on_ground and math.hypot(*tr.position_ned[:2]) < 1.5
    client.mav.mission_clear_all_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
    assert client.wait_type("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    client.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
    assert client.wait_type("MISSION_COUNT").count == 0


def test_guided_commands_and_acks(client, vehicle):
    ap = vehicle.autopilot
    client.run(1.0)
    # GUIDED is accepted while disarmed (ArduCopter checks position only when armed) ...
    assert client.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4).result == 0
    ack = client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == M.MAV_RESULT_FAILED  # ... but arming needs the position estimate, with a reason
    client.run(0.2)
    assert any(m.get_type() == "STATUSTEXT" and m.text == "Arm: Need Position Estimate" and m.severity == 2
               for m in client.log)
    client.run(3.0)
    assert client.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
    assert client.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 12).result == 0
    client.run(10.0)
    assert -vehicle.truth().position_ned[2] == pytest.approx(12.0, abs=0.4)
    lat, lon, _ = ap.global_of(25.0, 10.0, 0.0)
    client.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0,
                                0, float("nan"), int(lat * 1e7), int(lon * 1e7), 12.0)
    assert client.wait_type("COMMAND_ACK", cond=lambda m: m.command == M.MAV_CMD_DO_REPOSITION).result == 0
    client.run(15.0)
    p = vehicle.truth().position_ned
    assert math.hypot(p[0] - 25.0, p[1] - 10.0) < 1.5
    client.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, 0, 20, -15, 0,
                                                  0, 0, 0, 0, 0, 0, 0)
    client.run(15.0)
    p = vehicle.truth().position_ned
    assert math.hypot(p[0], p[1] - 20.0) < 1.0 and -p[2] == pytest.approx(15.0, abs=0.4)
    client.mav.set_position_target_global_int_send(0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0b110111000111,
                                                   0, 0, 0, 2.0, 0.0, 0.0, 0, 0, 0, 0, 0)  # velocity north
    client.run(2.0)
    assert vehicle.truth().velocity_ned[0] == pytest.approx(2.0, abs=0.5)
    assert client.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 3.0).result == 0
    assert client.command(M.MAV_CMD_NAV_LAND).result == 0
    client.run(40.0)
    assert not vehicle.truth().armed


def test_several_tcp_clients_and_udp_transports():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        out_port = s.getsockname()[1]
    v = SitlVehicle(HOME, np.random.default_rng(1), tcp_port=0, udp_ports=[0], udp_out=[("127.0.0.1", out_port)])
    try:
        udp_port = v.addresses["udp"][0][1]
        a = LockstepClient(v)
        b = LockstepClient(v)
        c = LockstepClient(v, f"udpout:127.0.0.1:{udp_port}")  # vehicle listens, replies to sender
        d = LockstepClient(v, f"udpin:127.0.0.1:{out_port}")  # vehicle streams to us (--out)
        for cl in (a, b, c, d):
            cl.step(0.1)
        for _ in range(30):
            for cl in (a, b, c, d):
                cl.step(0.1)
        for cl in (a, b, c, d):
            assert count(cl.log, "HEARTBEAT") >= 2, cl.conn
        d.mav.param_request_read_send(1, 1, b"RTL_ALT", -1)
        c.mav.param_request_read_send(1, 1, b"WPNAV_SPEED", -1)
        pv_d = d.wait_type("PARAM_VALUE")
        pv_c = [m for m in c.run(0.3) if m.get_type() == "PARAM_VALUE"]
        assert pv_d.param_id == "RTL_ALT" and pv_c and pv_c[0].param_id == "WPNAV_SPEED"
        for cl in (a, b, c, d):
            cl.close()
    finally:
        v.close()


def test_raw_imu_and_system_time_are_simulation_values(client, vehicle):
    client.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_RAW_SENSORS, 2, 1)
    client.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_EXTRA3, 2, 1)
    client.step()
    msgs = client.run(3.0)
    imu = [m for m in msgs if m.get_type() == "RAW_IMU"][-1]
    assert imu.zacc == pytest.approx(-1000, abs=20) and abs(imu.xacc) < 20  # -1 g at rest
    st = [m for m in msgs if m.get_type() == "SYSTEM_TIME"][-1]
    assert (st.time_unix_usec - 1_765_000_000_000_000) / 1000 == pytest.approx(st.time_boot_ms, abs=1)
    assert st.time_boot_ms / 1000 == pytest.approx(vehicle.time, abs=0.6)
    bs = [m for m in msgs if m.get_type() == "BATTERY_STATUS"][-1]
    assert bs.voltages[0] == pytest.approx(vehicle.truth().battery_voltage * 1000, abs=30) and bs.battery_remaining > 95
