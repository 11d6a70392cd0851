"""Same seed → the same telemetry bytes (lockstep), and the same trajectory lockstep or paced."""

import hashlib

import numpy as np
import pytest

from sitl.clock import SimClock
from sitl.flight_model import Wind
from sitl.vehicle import SitlVehicle

from .helpers import HOME, LockstepClient, mavutil

M = mavutil.mavlink
WIND = Wind(north_mps=3.0, east_mps=1.0, turbulence="light", turbulence_wind_20ft_mps=4.0)


def scripted_flight(seed: int) -> tuple[str, int, tuple]:
    out = []
    v = SitlVehicle(HOME, np.random.default_rng(seed), tcp_port=0, wind=WIND,
                    on_mavlink=lambda t, d, b: out.append(b) if d == "out" else None)
    try:
        c = LockstepClient(v)
        c.step()
        c.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_ALL, 10, 1)
        c.run(9.0)
        c.mav.set_mode_send(1, 1, 4)
        c.step()
        c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 8)
        c.run(8.0)
        c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, 15, 5, -8, 0, 0,
                                                 0, 0, 0, 0, 0, 0)
        c.run(6.0)
        c.close()
        truth = v.truth()
    finally:
        v.close()
    return hashlib.sha256(b"".join(out)).hexdigest(), len(out), truth.position_ned


def test_same_seed_same_telemetry_bytes():
    a = scripted_flight(11)
    b = scripted_flight(11)
    c = scripted_flight(12)
    assert a[1] > 1000
    assert a == b
    assert a[0] != c[0] and a[2] != c[2]
    assert a[2][0] == pytest.approx(15.0, abs=3.0)  # it did fly the leg


def _fly(clock: SimClock, seed: int):
    v = SitlVehicle(HOME, np.random.default_rng(seed), tcp_port=None, wind=WIND)
    ap = v.autopilot
    try:
        while v.time < 12.0 - 1e-9:
            t = clock.next_tick()
            if abs(t - 9.0) < 1e-9:
                ap.set_mode("GUIDED")
                ap.arm()
                ap.takeoff(6.0)
            v.advance_to(t)
        return v.truth()
    finally:
        v.close()


def test_lockstep_and_paced_give_the_same_trajectory_to_the_bit():
    lock = _fly(SimClock(None, quantum_s=0.05), 3)
    paced = _fly(SimClock(speedup=400.0, quantum_s=0.05), 3)
    assert lock.armed and -lock.position_ned[2] > 1.0
    assert lock == paced


def test_clock_validates_and_paces():
    with pytest.raises(ValueError, match="speedup"):
        SimClock(speedup=0.0)
    with pytest.raises(ValueError, match="quantum"):
        SimClock(quantum_s=5.0)
    import time

    clk = SimClock(speedup=50.0, quantum_s=0.01)
    w0 = time.monotonic()
    while clk.t < 1.0 - 1e-9:
        clk.next_tick()
    assert time.monotonic() - w0 == pytest.approx(1.0 / 50.0, abs=0.015)
