"""Garbage, malformed and out-of-range MAVLink never stops the endpoint; the vehicle then flies normally."""

import math
import socket
import struct

import numpy as np

from sitl.sensors import SensorConfig
from sitl.vehicle import SitlVehicle

from .helpers import HOME, LockstepClient, mavutil

M = mavutil.mavlink


def test_fuzz_then_fly():
    rng = np.random.default_rng(1234)
    v = SitlVehicle(HOME, np.random.default_rng(5), tcp_port=0, udp_ports=[0],
                    sensors=SensorConfig(fix_time_s=1.0, ekf_ready_s=3.0))
    try:
        tcp = v.addresses["tcp"]
        udp = v.addresses["udp"][0]
        raw_tcp = socket.create_connection(tcp)
        raw_udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        c = LockstepClient(v)
        c.step()
        mav = c.mav
        # 1. random bytes, including plenty of MAVLink start markers, on TCP and UDP
        for _ in range(50):
            blob = rng.integers(0, 256, int(rng.integers(1, 600)), dtype=np.uint8)
            blob[rng.random(blob.size) < 0.05] = 0xFD
            raw_tcp.sendall(blob.tobytes())
            raw_udp.sendto(blob.tobytes()[:1400], udp)
            c.step(0.05)
        # 2. valid frames with flipped CRC bytes, truncated frames, MAVLink 1 frames
        good = M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav)
        raw_tcp.sendall(good[:-1] + bytes([good[-1] ^ 0xFF]))
        raw_tcp.sendall(good[: len(good) // 2])
        raw_tcp.sendall(b"\xfe\x09\x00\xff\xbe\x00" + b"\x00" * 11)
        c.step(0.2)
        # a client that connects and drops mid-stream
        s = socket.create_connection(tcp)
        s.sendall(good[:5])
        s.close()
        c.step(0.2)
        c.run(3.0)
        assert not v.autopilot.armed  # the corrupted arm command was not applied
        # 3. out-of-range and unknown requests are answered
        nan = float("nan")
        cases = [
            ((M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10), M.MAV_RESULT_FAILED),  # not armed / not GUIDED
            ((M.MAV_CMD_COMPONENT_ARM_DISARM, 7), M.MAV_RESULT_DENIED),
            ((M.MAV_CMD_COMPONENT_ARM_DISARM, nan), M.MAV_RESULT_DENIED),
            ((M.MAV_CMD_DO_SET_MODE, 1, 99), M.MAV_RESULT_UNSUPPORTED),
            ((M.MAV_CMD_DO_CHANGE_SPEED, 1, -3), M.MAV_RESULT_FAILED),  # ArduCopter: speed ≤ 0
            ((M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -77), M.MAV_RESULT_DENIED),
            ((M.MAV_CMD_CONDITION_YAW, 720), M.MAV_RESULT_DENIED),
            ((31999,), M.MAV_RESULT_UNSUPPORTED),
            ((M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1), M.MAV_RESULT_UNSUPPORTED),
        ]
        for (cmd, *params), expected in cases:
            ack = c.command(cmd, *params)
            assert ack is not None and ack.result == expected, (cmd, params, ack)
        mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 42)
        assert c.wait_type("COMMAND_ACK").result == M.MAV_RESULT_UNSUPPORTED
        mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32)
        mav.param_set_send(1, 1, b"ANGLE_MAX", nan, M.MAV_PARAM_TYPE_REAL32)
        mav.param_request_read_send(1, 1, b"", 30000)
        mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, nan, 0, -10, 0, 0, 0,
                                               0, 0, 0, 0, 0)
        mav.set_position_target_global_int_send(0, 1, 1, 6, 0b110111111000, 2_000_000_000, 0, 10, 0, 0, 0, 0, 0, 0,
                                                0, 0)
        mav.request_data_stream_send(1, 1, 77, 200, 1)
        mav.mission_count_send(1, 1, 2, M.MAV_MISSION_TYPE_MISSION)
        req = c.wait_type("MISSION_REQUEST_INT")
        assert req.seq == 0
        mav.send(M.MAVLink_mission_item_int_message(1, 1, 0, 6, 16, 0, 1, 0, 0, 0, 0, 1_000_000_000, 0, 10, 0))
        ack = c.wait_type("MISSION_ACK")
        assert ack.type == M.MAV_MISSION_INVALID_PARAM5_X  # latitude 100 degrees
        mav.mission_request_int_send(1, 1, 55, 0)
        assert c.wait_type("MISSION_ACK").type == M.MAV_MISSION_INVALID_SEQUENCE
        # a message addressed to another system is ignored
        mav.command_long_send(42, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        c.run(1.0)
        assert v.autopilot.params["ANGLE_MAX"] == 3000
        assert v.endpoint.stats["bad"] > 0
        # 4. and it flies normally afterwards
        c.run(2.0)
        assert c.command(M.MAV_CMD_DO_SET_MODE, 1, 4).result == 0
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
        assert c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10).result == 0
        c.run(12.0)
        p = v.truth().position_ned
        assert abs(-p[2] - 10.0) < 0.5 and math.hypot(p[0], p[1]) < 2.0
        raw_tcp.close()
        raw_udp.close()
        c.close()
    finally:
        v.close()


def test_struct_garbage_is_only_logged():
    seen = []
    v = SitlVehicle(HOME, np.random.default_rng(1), tcp_port=0, on_mavlink=lambda t, d, b: seen.append((d, b)))
    try:
        s = socket.create_connection(v.addresses["tcp"])
        s.sendall(struct.pack("<64I", *range(64)))
        v.advance_to(0.5)
        v.advance_to(1.5)
        assert any(d == "out" for d, _ in seen) and not any(d == "in" for d, _ in seen)
        s.close()
    finally:
        v.close()


def test_many_udp_senders_do_not_grow_the_link_table():
    from sitl.mavlink_endpoint import MAX_UDP_PEERS

    v = SitlVehicle(HOME, np.random.default_rng(1), tcp_port=None, udp_ports=[0])
    try:
        addr = v.addresses["udp"][0]
        socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(3 * MAX_UDP_PEERS)]
        for i, s in enumerate(socks):
            s.sendto(bytes([0xFD, 9, 0, 0, i % 256]) + b"junk", addr)
            v.advance_to(0.01 * (i + 1))
        assert len(v.endpoint.links) == MAX_UDP_PEERS
        for s in socks:
            s.close()
    finally:
        v.close()
