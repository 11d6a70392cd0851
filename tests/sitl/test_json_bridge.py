"""SIM_JSON protocol tests that need no arducopter: a scripted client plays ArduPilot's side.

The client builds servo packets exactly as ArduPilot's ``JSON::output_servos`` lays them out and reads the
replies the way ``JSON::recv_fdm``/``parse_sensors`` do (newlines to NUL, parse between the last two NULs, a
``strstr`` for each key, two characters skipped after it, ``sscanf("[%f, %f, %f]")``), so a reply that ArduPilot
would misread fails here.
"""

from __future__ import annotations

import json
import math
import re
import socket
import struct

import numpy as np
import pytest

from sitl.json_bridge import (
    MAGIC_16,
    MAGIC_32,
    EscRange,
    FlightModelPhysics,
    JsonBridge,
    JsonBridgeServer,
    PhysicsState,
    ServoPacket,
    ServoPacketError,
    format_reply,
    json_port,
    mavlink_tcp_port,
    parse_servo_packet,
    pwm_to_motors,
)

HOME = (52.2297, 21.0122, 110.0)
RATE = 1200
G = 9.80665


# ---------------------------------------------------------------------------------------------------------------
# ArduPilot's side, re-implemented from SIM_JSON.cpp's behaviour
# ---------------------------------------------------------------------------------------------------------------

_FLOAT = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
# sscanf: a blank in the format matches any run of white space (also none); other characters match exactly
_VEC3 = re.compile(rf"\[({_FLOAT}),\s*({_FLOAT}),\s*({_FLOAT})\]")
_VEC4 = re.compile(rf"\[({_FLOAT}),\s*({_FLOAT}),\s*({_FLOAT}),\s*({_FLOAT})\]")
_KEYS = [  # section, key, kind, required (SIM_JSON.h keytable)
    ("", "timestamp", "double", True),
    ("imu", "gyro", "vec3", True),
    ("imu", "accel_body", "vec3", True),
    ("", "position", "vec3", True),
    ("", "attitude", "vec3", False),
    ("", "quaternion", "quat", False),
    ("", "velocity", "vec3", True),
    ("", "no_time_sync", "bool", False),
]


def ardupilot_parse(line: str) -> dict | None:
    """Parse one sensor line as SIM_JSON::parse_sensors does; None where ArduPilot would reject it."""
    out: dict = {}
    for section, key, kind, required in _KEYS:
        p = line.find(section)
        if p < 0:
            if required:
                return None
            continue
        p += len(section) + 1
        q = line.find(key, p)
        if q < 0:
            if required:
                return None
            continue
        text = line[q + len(key) + 2:]
        if kind == "double":
            m = re.match(_FLOAT, text)  # atof: leading blanks allowed, but we want none
            if m is None:
                return None
            out[key] = float(m.group(0))
        elif kind == "bool":
            m = re.match(r"\d+", text)  # strtoull: "true" reads as 0
            out[key] = bool(int(m.group(0))) if m else False
        else:
            m = (_VEC4 if kind == "quat" else _VEC3).match(text)
            if m is None:
                return None  # "Failed to parse Vector3f": ArduPilot keeps the old values
            out[key] = [float(v) for v in m.groups()]
    if "attitude" not in out and "quaternion" not in out:
        return None
    return out


class ArduPilotReceiver:
    """SIM_JSON's receive buffer: '\\n' -> NUL, parse the text between the last two NULs, keep the tail."""

    def __init__(self) -> None:
        self.buffer = bytearray()

    def feed(self, datagram: bytes) -> dict | None:
        self.buffer += datagram.replace(b"\n", b"\0")
        p2 = self.buffer.rfind(b"\0")
        if p2 <= 0:
            return None
        p1 = self.buffer.rfind(b"\0", 0, p2)
        if p1 < 0:
            return None
        parsed = ardupilot_parse(self.buffer[p1 + 1:p2].decode("ascii"))
        if parsed is not None:
            del self.buffer[:p2]
        return parsed


class ScriptedArduPilot:
    """A UDP client that sends servo packets like arducopter and reads replies like it."""

    def __init__(self, address: tuple[str, int]) -> None:
        self.address = address
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.receiver = ArduPilotReceiver()
        self.frame_count = 0

    def send(self, pwm, frame_count: int | None = None, rate: int = RATE, channels: int = 16) -> None:
        pwm = list(pwm) + [1500] * (channels - len(pwm))
        fc = self.frame_count if frame_count is None else frame_count
        self.sock.sendto(ServoPacket(rate, fc, tuple(pwm)).encode(), self.address)

    def recv_raw(self, timeout: float = 2.0) -> bytes:
        self.sock.settimeout(timeout)
        data, _ = self.sock.recvfrom(65536)
        return data

    def exchange(self, pwm, frame_count: int | None = None, rate: int = RATE, channels: int = 16):
        """One ArduPilot frame: send, receive, parse; the frame counter then moves on like ArduPilot's."""
        self.send(pwm, frame_count, rate, channels)
        raw = self.recv_raw()
        parsed = self.receiver.feed(raw)
        assert parsed is not None, f"ArduPilot could not parse {raw!r}"
        self.frame_count = (self.frame_count if frame_count is None else frame_count) + 1
        return raw, parsed

    def assert_silent(self, timeout: float = 0.3) -> None:
        self.sock.settimeout(timeout)
        with pytest.raises(TimeoutError):
            self.sock.recvfrom(65536)

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def server():
    physics = FlightModelPhysics.create(HOME, np.random.default_rng(3))
    srv = JsonBridgeServer(JsonBridge(physics), port=0).start()
    yield srv
    srv.close()


@pytest.fixture
def client(server):
    c = ScriptedArduPilot(server.address)
    yield c
    c.close()


IDLE = [1000] * 4
FULL = [2000] * 4


# ---------------------------------------------------------------------------------------------------------------
# packets and motors
# ---------------------------------------------------------------------------------------------------------------


def test_servo_packets_16_and_32_decode_as_ardupilot_lays_them_out():
    pwm16 = tuple(range(1000, 1016))
    raw16 = struct.pack("<HHI16H", 18458, 1200, 77, *pwm16)
    assert len(raw16) == 40
    assert parse_servo_packet(raw16) == ServoPacket(1200, 77, pwm16)
    pwm32 = tuple(range(1100, 1132))
    raw32 = struct.pack("<HHI32H", 29569, 400, 2**32 - 1, *pwm32)
    assert len(raw32) == 72
    assert parse_servo_packet(raw32) == ServoPacket(400, 2**32 - 1, pwm32)
    assert ServoPacket(400, 5, pwm32).encode() == struct.pack("<HHI32H", MAGIC_32, 400, 5, *pwm32)
    assert ServoPacket(400, 5, pwm16).encode()[:2] == struct.pack("<H", MAGIC_16)


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"", "too short"),
        (b"\x1aH\xb0\x04", "too short"),
        (struct.pack("<HHI16H", 1234, 1200, 0, *[1500] * 16), "neither 18458"),
        (struct.pack("<HHI16H", MAGIC_32, 1200, 0, *[1500] * 16), "must be 72 bytes"),
        (struct.pack("<HHI32H", MAGIC_16, 1200, 0, *[1500] * 32), "must be 40 bytes"),
        (struct.pack("<HHI16H", MAGIC_16, 0, 0, *[1500] * 16), "frame_rate is 0"),
    ],
)
def test_bad_servo_packets_are_refused_with_the_reason(data, reason):
    with pytest.raises(ServoPacketError, match=reason):
        parse_servo_packet(data)


def test_pwm_maps_to_esc_commands_in_arducopter_motor_order():
    pwm = [1000, 1250, 1500, 2000, 1900, 1100]  # SERVO5.. are not motors of a quad
    assert np.allclose(pwm_to_motors(pwm), [0.0, 0.25, 0.5, 1.0])
    assert np.allclose(pwm_to_motors([0, 900, 2100, 65535]), [0.0, 0.0, 1.0, 1.0])  # no pulse = off
    assert np.allclose(pwm_to_motors([1100, 1200, 1300, 1400], EscRange(1100, 1900)), [0, 0.125, 0.25, 0.375])
    with pytest.raises(ValueError, match="MOT_PWM_MIN/MAX"):
        EscRange(2000, 1000)
    with pytest.raises(ValueError, match="need 4 PWM channels"):
        pwm_to_motors([1500, 1500])


def test_ports_follow_arducopter_instances():
    assert [json_port(i) for i in (0, 1, 3)] == [9002, 9012, 9032]
    assert [mavlink_tcp_port(i) for i in (0, 2)] == [5760, 5780]
    with pytest.raises(ValueError, match="instance"):
        json_port(-1)


# ---------------------------------------------------------------------------------------------------------------
# replies
# ---------------------------------------------------------------------------------------------------------------


def _state(**overrides) -> PhysicsState:
    base = dict(gyro=[0.1, -0.2, 0.3], accel_body=[0.0, 0.0, -G], position=[1.5, -2.0, -3.25],
                velocity=[0.5, 0.25, -1.0], quaternion=[1.0, 0.0, 0.0, 0.0])
    base.update(overrides)
    return PhysicsState(**base)


def test_reply_is_compact_json_that_ardupilots_scanner_reads():
    line = format_reply(12.5, _state(), no_time_sync=True).decode("ascii")
    assert ": " not in line and ", " not in line and " " not in line
    doc = json.loads(line)
    assert doc["imu"]["accel_body"] == [0.0, 0.0, -G]
    parsed = ardupilot_parse(line)
    assert parsed == {"timestamp": 12.5, "gyro": [0.1, -0.2, 0.3], "accel_body": [0.0, 0.0, -G],
                      "position": [1.5, -2.0, -3.25], "quaternion": [1.0, 0.0, 0.0, 0.0],
                      "velocity": [0.5, 0.25, -1.0], "no_time_sync": True}
    # the scanner really does break on a space after a colon: the check above can fail
    assert ardupilot_parse(json.dumps(doc)) is None


def test_reply_text_is_what_a_json_encoder_writes():
    rng = np.random.default_rng(0)
    for _ in range(200):
        v = rng.standard_normal(16) * 10.0 ** rng.integers(-12, 8, 16)
        state = PhysicsState(gyro=v[0:3], accel_body=v[3:6], position=v[6:9], velocity=v[9:12], quaternion=v[12:16])
        t = float(rng.uniform(0, 1e5))
        doc = {"timestamp": t, "imu": {"gyro": list(v[0:3]), "accel_body": list(v[3:6])}, "position": list(v[6:9]),
               "velocity": list(v[9:12]), "quaternion": list(v[12:16])}
        expect = json.dumps(json.loads(json.dumps(doc, default=float)), separators=(",", ":"))
        assert format_reply(t, state).decode() == expect
        assert json.loads(format_reply(t, state, no_time_sync=True))["no_time_sync"] == 1


def test_non_finite_state_is_refused_naming_the_field():
    with pytest.raises(ValueError, match="velocity is not finite"):
        _state(velocity=[0.0, math.nan, 0.0])
    with pytest.raises(ValueError, match="quaternion must have 4 components"):
        _state(quaternion=[1.0, 0.0, 0.0])


def test_replies_are_newline_framed_with_a_leading_newline_first(client):
    raw0, _ = client.exchange(IDLE)
    raw1, _ = client.exchange(IDLE)
    raw2, _ = client.exchange(IDLE)
    assert raw0.startswith(b"\n{") and raw0.endswith(b"}\n") and raw0.count(b"\n") == 2
    for raw in (raw1, raw2):
        assert raw.startswith(b"{") and raw.endswith(b"}\n") and raw.count(b"\n") == 1
    # without the leading newline ArduPilot could not have parsed the first reply
    assert ArduPilotReceiver().feed(raw0[1:]) is None


def test_timestamps_advance_by_exactly_one_step_per_packet(client):
    stamps = [client.exchange(IDLE)[1]["timestamp"] for _ in range(240)]
    assert stamps[0] == pytest.approx(1 / RATE, abs=1e-15)
    steps = np.diff(stamps)
    assert np.max(np.abs(steps - 1 / RATE)) < 1e-12
    assert stamps[-1] == pytest.approx(240 / RATE, abs=1e-12)
    # SIM_RATE_HZ changed mid-flight: the step follows the packet's frame rate
    more = [client.exchange(IDLE, rate=400)[1]["timestamp"] for _ in range(40)]
    assert more[0] - stamps[-1] == pytest.approx(1 / 400, abs=1e-12)
    assert np.max(np.abs(np.diff(more) - 1 / 400)) < 1e-12


def test_a_repeated_frame_gets_the_same_reply_without_stepping(server, client):
    for _ in range(10):
        client.exchange(FULL)
    steps = server.bridge.stats.steps
    last = client.frame_count - 1
    client.send(FULL, frame_count=last)  # ArduPilot re-sends when it saw no reply
    again = client.recv_raw()
    assert server.bridge.stats.steps == steps and server.bridge.stats.repeats == 1
    assert server.bridge._last_reply == again
    t_again = json.loads(again)["timestamp"]
    _, nxt = client.exchange(FULL)
    assert t_again == pytest.approx(10 / RATE, abs=1e-12)
    assert nxt["timestamp"] - t_again == pytest.approx(1 / RATE, abs=1e-12)


def test_frame_count_going_back_resets_the_physics(server, client):
    for _ in range(RATE):  # one second at full throttle: well off the ground
        _, climbing = client.exchange(FULL)
    assert climbing["position"][2] < -2.0
    raw, restarted = client.exchange(IDLE, frame_count=0)  # a restarted arducopter counts from 0 again
    assert server.bridge.stats.resets == 1
    assert raw.startswith(b"\n{")  # a new ArduPilot has an empty buffer: a new session
    assert restarted["timestamp"] == pytest.approx(1 / RATE, abs=1e-15)
    assert restarted["position"][2] == pytest.approx(0.0, abs=0.01)  # back on its legs at home (resting CG)
    assert np.allclose(restarted["velocity"], 0.0, atol=0.01)
    assert np.allclose(restarted["position"][:2], 0.0, atol=1e-3)


def test_garbage_gets_no_reply_and_does_not_disturb_the_session(server, client):
    rng = np.random.default_rng(7)
    client.exchange(IDLE)
    client.exchange(IDLE)
    garbage = [rng.bytes(n) for n in (1, 7, 39, 40, 41, 72, 500)]
    garbage += [b"", struct.pack("<HHI16H", 4242, RATE, 2, *[1500] * 16), b"GET / HTTP/1.0\r\n\r\n"]
    garbage += [struct.pack("<HHI16H", MAGIC_16, 0, 2, *[1500] * 16)]
    for g in garbage:
        if g[:2] in (struct.pack("<H", MAGIC_16), struct.pack("<H", MAGIC_32)) and len(g) in (40, 72):
            continue  # random bytes that happen to be a valid packet
        client.sock.sendto(g, server.address)
    client.assert_silent()
    assert server.bridge.stats.garbage >= len(garbage) - 1
    _, after = client.exchange(IDLE)
    assert after["timestamp"] == pytest.approx(3 / RATE, abs=1e-12)


def test_32_channel_packets_fly_the_same_motors(server, client):
    for _ in range(RATE // 2):
        _, s32 = client.exchange(FULL, channels=32)
    assert server.bridge.stats.channels == 32
    assert s32["position"][2] < -0.3  # lifted off


def test_copies_queued_before_an_answer_get_one_reply():
    physics = FlightModelPhysics.create(HOME, np.random.default_rng(3))
    with JsonBridgeServer(JsonBridge(physics), port=0) as srv:  # polled by hand, no thread
        c = ScriptedArduPilot(srv.address)
        try:
            for _ in range(3):  # ArduPilot re-sent while the harness held the physics
                c.send(IDLE, frame_count=0)
            assert srv.poll(timeout=1.0) == 1
            c.recv_raw()
            c.assert_silent(0.2)
            assert srv.bridge.stats.steps == 1
        finally:
            c.close()


# ---------------------------------------------------------------------------------------------------------------
# physics through the protocol
# ---------------------------------------------------------------------------------------------------------------


def test_idle_stays_on_the_ground_and_full_throttle_climbs(client, server):
    for _ in range(2 * RATE):
        _, idle = client.exchange(IDLE)
    assert idle["position"][2] == pytest.approx(0.0, abs=0.01)  # home is the resting CG
    assert np.allclose(idle["velocity"], 0.0, atol=0.01)
    assert idle["accel_body"] == pytest.approx([0.0, 0.0, -G], abs=0.05)  # an accelerometer at rest: -g up
    assert idle["quaternion"] == pytest.approx([1.0, 0.0, 0.0, 0.0], abs=1e-3)

    z, vz = [], []
    for _ in range(2 * RATE):
        _, s = client.exchange(FULL)
        z.append(s["position"][2])
        vz.append(s["velocity"][2])
    assert z[-1] < -8.0 and vz[-1] < -4.0  # climbing (NED: down negative)
    assert np.all(np.diff(z[RATE // 4:]) < 0)


def _rotation(q) -> np.ndarray:
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def test_reported_specific_force_explains_the_reported_velocity(client):
    """dv/dt (NED) = R(q) f_body + g: ties accel_body, quaternion and velocity to the same frames.

    A wrong frame (FLU for FRD, body->NED inverted, gravity included) is off by several m/s² at this tilt;
    what remains (< 1 m/s²) is the accelerometer sitting a few cm from the CG while the frame spins up.
    """
    for _ in range(RATE // 2):
        client.exchange([1900] * 4)
    frames = [client.exchange([1950, 1850, 1900, 1950])[1] for _ in range(3 * RATE // 10)]
    errors = []
    for a, b in zip(frames[:-1], frames[1:]):
        dv = (np.array(b["velocity"]) - np.array(a["velocity"])) * RATE
        f_ned = 0.5 * (_rotation(a["quaternion"]) @ a["accel_body"] + _rotation(b["quaternion"]) @ b["accel_body"])
        errors.append(dv - f_ned - [0.0, 0.0, G])
    assert np.max(np.abs(errors)) < 1.0, np.max(np.abs(errors), axis=0)
    tilt = 2 * math.degrees(math.asin(min(1.0, math.hypot(*frames[-1]["quaternion"][1:3]))))
    assert tilt > 20.0  # the check above had a rotation to get wrong
    assert frames[-1]["position"][2] < -1.0  # and no ground contact in the window


@pytest.mark.parametrize(
    ("raised", "axis", "sign"),
    [
        ((1, 3), 1, +1),  # front motors up: nose up, pitch rate q > 0
        ((2, 4), 1, -1),  # rear motors up: nose down
        ((1, 4), 0, -1),  # right motors up: roll left, p < 0
        ((2, 3), 0, +1),  # left motors up: roll right
        ((1, 2), 2, +1),  # CCW props up: their reaction turns the frame clockwise, r > 0
        ((3, 4), 2, -1),  # CW props up: yaw left
    ],
)
def test_servo_channels_drive_the_quad_x_motors_arducopter_expects(client, raised, axis, sign):
    for _ in range(RATE // 2):  # lift off evenly first (no ground friction in the way)
        client.exchange([1750] * 4)
    pwm = [1900 if servo in raised else 1600 for servo in (1, 2, 3, 4)]
    for _ in range(RATE // 5):
        _, s = client.exchange(pwm)
    rates = np.array(s["gyro"])
    assert sign * rates[axis] > 0.2, rates
    others = [i for i in range(3) if i != axis]
    assert np.all(np.abs(rates[others]) < 0.5 * abs(rates[axis])), rates


def test_same_packets_same_bytes():
    def run() -> list[bytes]:
        bridge = JsonBridge(FlightModelPhysics.create(HOME, np.random.default_rng(11)))
        out = []
        for k in range(600):
            pwm = [1000 + (k * 7) % 1000, 1800, 1700, 1900] + [1500] * 12
            out.append(bridge.handle(ServoPacket(RATE, k, tuple(pwm)).encode()))
        return out

    assert run() == run()
