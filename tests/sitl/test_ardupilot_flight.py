"""A real arducopter flies the JSBSim F450 through SIM_JSON: hover, GUIDED take-off to 25 m, AUTO mission,
RTL and landing.

Needs an ArduPilot SITL binary: ``ARDUCOPTER=/path/to/arducopter pytest tests/sitl/test_ardupilot_flight.py``
(build: ArduPilot's ``./waf configure --board sitl && ./waf copter``, then ``build/sitl/bin/arducopter``);
skipped otherwise. The tests share one flight, in file order, as ArduPilot's own autotest does: boot (the EKF
needs ~40 s of GNSS before arming is allowed), take off, hover, go to a point, fly a mission, return and land.
Every check compares what ArduPilot reports over MAVLink with the physics' truth, so a frame or sign error in
the bridge shows up as a disagreement (or as a crash).
"""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest

from sitl.ardupilot.launcher import ARDUCOPTER_ENV, ArduCopterOptions, ArduPilotSitl, find_arducopter, free_instance
from sitl.json_bridge import FlightModelPhysics, mavlink_tcp_port

pytestmark = [
    pytest.mark.arducopter,
    pytest.mark.slow,
    pytest.mark.skipif(not os.environ.get(ARDUCOPTER_ENV),
                       reason=f"no arducopter SITL binary: set {ARDUCOPTER_ENV}=/path/to/arducopter to fly these"),
]

GROUND = (52.2297, 21.0122, 110.0)
COPTER_MODES = {"STABILIZE": 0, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9}
TAKEOFF_ALT = 25.0


def _ned_offset(home, lat, lon) -> tuple[float, float]:
    north = math.radians(lat - home[0]) * 6378137.0
    east = math.radians(lon - home[1]) * 6378137.0 * math.cos(math.radians(home[0]))
    return north, east


def _offset_latlon(home, north: float, east: float) -> tuple[float, float]:
    lat = home[0] + math.degrees(north / 6378137.0)
    lon = home[1] + math.degrees(east / (6378137.0 * math.cos(math.radians(home[0]))))
    return lat, lon


class Gcs:
    """A small pymavlink ground station that waits in *simulated* time (the physics clock)."""

    def __init__(self, vehicle: ArduPilotSitl) -> None:
        from pymavlink import mavutil

        self.mavutil = mavutil
        self.vehicle = vehicle
        self.conn = mavutil.mavlink_connection(vehicle.mavlink_url, source_system=245, source_component=190,
                                               autoreconnect=True)
        self.last: dict[str, object] = {}
        self.texts: list[str] = []
        self.reached: list[int] = []
        self.mission_msgs: list = []

    def pump(self, wall: float = 0.05) -> None:
        deadline = time.monotonic() + wall
        while True:
            msg = self.conn.recv_match(blocking=True, timeout=max(0.0, deadline - time.monotonic()))
            if msg is None:
                return
            kind = msg.get_type()
            self.last[kind] = msg
            if kind == "STATUSTEXT":
                self.texts.append(msg.text)
            elif kind == "MISSION_ITEM_REACHED":
                self.reached.append(msg.seq)
            elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"):
                self.mission_msgs.append(msg)
            if time.monotonic() > deadline:
                return

    def wait(self, what: str, condition, sim_timeout: float, wall_timeout: float | None = None):
        """Pump messages until ``condition()`` is truthy; fail after ``sim_timeout`` simulated seconds."""
        t_end = self.vehicle.time + sim_timeout
        wall_end = time.monotonic() + (wall_timeout if wall_timeout is not None else 60.0 + 10.0 * sim_timeout)
        while True:
            self.pump()
            result = condition()
            if result:
                return result
            if self.vehicle.time > t_end or time.monotonic() > wall_end:
                pytest.fail(f"{what}: not within {sim_timeout} s (sim t={self.vehicle.time:.1f} s); "
                            f"last STATUSTEXT: {self.texts[-5:]}; arducopter:\n{self.vehicle.process.tail_log(15)}")

    def command(self, command: int, *params: float, accept: bool = True) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.last.pop("COMMAND_ACK", None)
        self.conn.mav.command_long_send(1, 1, command, 0, *p)
        ack = self.wait(f"COMMAND_ACK for {command}",
                        lambda: (a := self.last.get("COMMAND_ACK")) is not None and a.command == command and a,
                        sim_timeout=5.0)
        if accept:
            assert ack.result == 0, f"command {command} refused ({ack.result}); STATUSTEXT {self.texts[-5:]}"
        return ack.result

    def set_mode(self, name: str, sim_timeout: float = 5.0) -> None:
        """MAV_CMD_DO_SET_MODE, retried while refused (GUIDED needs a position estimate first)."""
        mode = COPTER_MODES[name]

        def accepted() -> bool:
            if self.command(176, 1, mode, accept=False) == 0:
                return True
            self.pump(0.5)
            return False

        self.wait(f"mode {name} accepted", accepted, sim_timeout=sim_timeout)
        self.wait(f"mode {name}", lambda: (h := self.last.get("HEARTBEAT")) is not None and h.custom_mode == mode,
                  sim_timeout=5.0)

    def armed(self) -> bool:
        h = self.last.get("HEARTBEAT")
        return h is not None and bool(h.base_mode & 128)

    def rel_alt(self) -> float:
        return self.last["GLOBAL_POSITION_INT"].relative_alt / 1000.0

    def position(self) -> tuple[float, float]:
        g = self.last["GLOBAL_POSITION_INT"]
        return g.lat / 1e7, g.lon / 1e7


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    binary = find_arducopter()
    physics = FlightModelPhysics.create(GROUND, np.random.default_rng(2026))
    instance = free_instance(40)
    options = ArduCopterOptions(binary=binary, home=(*physics.home, 0.0), instance=instance, speedup=50,
                                workdir=tmp_path_factory.mktemp("arducopter"))
    vehicle = ArduPilotSitl(options, physics)
    vehicle.start()
    vehicle.run_free()
    gcs = Gcs(vehicle)
    try:
        gcs.conn.wait_heartbeat(timeout=60)
        for msg_id, hz in ((33, 10), (1, 2), (24, 2), (42, 2), (0, 2)):  # GLOBAL_POSITION_INT, SYS_STATUS, ...
            gcs.conn.mav.command_long_send(1, 1, 511, 0, msg_id, 1e6 / hz, 0, 0, 0, 0, 0)
        assert vehicle.mavlink_url.endswith(str(mavlink_tcp_port(instance)))
        yield vehicle, gcs
    finally:
        vehicle.stop()


def _truth(vehicle: ArduPilotSitl) -> np.ndarray:
    return np.array(vehicle.bridge.state.position)


def test_arms_in_guided_once_the_ekf_has_gnss(flight):
    vehicle, gcs = flight
    gcs.wait("GLOBAL_POSITION_INT", lambda: "GLOBAL_POSITION_INT" in gcs.last, sim_timeout=30)
    gcs.set_mode("GUIDED", sim_timeout=120)  # refused until the EKF has a position

    def try_arm():
        if gcs.command(400, 1, accept=False) == 0:  # MAV_CMD_COMPONENT_ARM_DISARM
            return True
        gcs.pump(0.5)
        return False

    gcs.wait("arming accepted (PreArm checks pass)", try_arm, sim_timeout=120)
    gcs.wait("armed heartbeat", gcs.armed, sim_timeout=5)
    assert abs(gcs.rel_alt()) < 0.5 and abs(_truth(vehicle)[2]) < 0.05  # still on the ground at home


def test_guided_takeoff_to_25_m(flight):
    vehicle, gcs = flight
    gcs.command(22, 0, 0, 0, 0, 0, 0, TAKEOFF_ALT)  # MAV_CMD_NAV_TAKEOFF, param7 = altitude above home
    gcs.wait("25 m", lambda: gcs.rel_alt() > TAKEOFF_ALT - 0.5, sim_timeout=40)
    assert -_truth(vehicle)[2] == pytest.approx(gcs.rel_alt(), abs=1.0)  # ArduPilot's estimate is our truth


def test_hover_holds_position_and_altitude(flight):
    vehicle, gcs = flight
    t_end = vehicle.time + 10.0
    start = _truth(vehicle)
    samples = []
    gcs.wait("10 s of hover", lambda: (samples.append(_truth(vehicle)) and False) or vehicle.time > t_end,
             sim_timeout=15)
    track = np.array(samples)
    assert np.max(np.abs(track[:, 2] + TAKEOFF_ALT)) < 1.0
    assert np.max(np.hypot(track[:, 0] - start[0], track[:, 1] - start[1])) < 1.5
    motors = vehicle.bridge.stats
    assert motors.garbage == 0 and motors.resets == 0


def test_guided_goto_a_point(flight):
    vehicle, gcs = flight
    home = vehicle.bridge.physics.home
    lat, lon = _offset_latlon(home, 40.0, 20.0)
    gcs.conn.mav.set_position_target_global_int_send(
        0, 1, 1, 6, 0b0000111111111000, int(lat * 1e7), int(lon * 1e7), TAKEOFF_ALT, 0, 0, 0, 0, 0, 0, 0, 0)
    gcs.wait("at (40 m N, 20 m E)", lambda: np.hypot(*(_truth(vehicle)[:2] - [40.0, 20.0])) < 1.5, sim_timeout=40)
    north, east = _ned_offset(home, *gcs.position())
    assert np.hypot(north - _truth(vehicle)[0], east - _truth(vehicle)[1]) < 1.5


def _upload_mission(gcs: Gcs, items: list[tuple[int, float, float, float]]) -> None:
    mav = gcs.mavutil.mavlink
    gcs.mission_msgs.clear()
    gcs.conn.mav.mission_count_send(1, 1, len(items), mav.MAV_MISSION_TYPE_MISSION)
    sent: set[int] = set()
    while True:
        msg = gcs.wait("mission request/ack", lambda: gcs.mission_msgs and gcs.mission_msgs.pop(0), sim_timeout=20)
        if msg.get_type() == "MISSION_ACK":
            assert msg.type == mav.MAV_MISSION_ACCEPTED, f"mission refused: {msg.type}"
            assert sent == set(range(len(items)))
            return
        cmd, lat, lon, alt = items[msg.seq]
        frame = mav.MAV_FRAME_GLOBAL if msg.seq == 0 else mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        gcs.conn.mav.mission_item_int_send(1, 1, msg.seq, frame, cmd, 0, 1, 0, 0, 0, 0,
                                           int(lat * 1e7), int(lon * 1e7), alt, mav.MAV_MISSION_TYPE_MISSION)
        sent.add(msg.seq)


def test_auto_mission(flight):
    vehicle, gcs = flight
    home = vehicle.bridge.physics.home
    legs = [(-30.0, 30.0), (-30.0, -30.0), (30.0, -30.0)]
    items = [(16, home[0], home[1], 0.0), (22, home[0], home[1], TAKEOFF_ALT)]  # home, takeoff
    items += [(16, *_offset_latlon(home, n, e), TAKEOFF_ALT) for n, e in legs]
    _upload_mission(gcs, items)
    gcs.reached.clear()
    gcs.set_mode("AUTO")
    visited = []

    def at_next():
        target = legs[len(visited)]
        if np.hypot(*(_truth(vehicle)[:2] - target)) < 2.5:
            visited.append(target)
        return len(visited) == len(legs)

    gcs.wait("every waypoint flown over", at_next, sim_timeout=150)
    gcs.wait("MISSION_ITEM_REACHED of the last waypoint", lambda: len(items) - 1 in gcs.reached, sim_timeout=10)


def test_rtl_lands_at_home_and_disarms(flight):
    vehicle, gcs = flight
    gcs.set_mode("RTL")
    gcs.wait("landed and disarmed", lambda: not gcs.armed(), sim_timeout=180)
    end = _truth(vehicle)
    assert np.hypot(end[0], end[1]) < 2.0
    assert abs(end[2]) < 0.1 and np.linalg.norm(vehicle.bridge.state.velocity) < 0.2
