"""A SitlVehicle hovering under a lockstep pymavlink client, for the fault and pilot-input tests."""

from __future__ import annotations

import math

import numpy as np

from sitl.sensors import SensorConfig
from sitl.vehicle import SitlVehicle

from .helpers import HOME, LockstepClient, mavutil

M = mavutil.mavlink


def hovering(seed: int = 5, alt: float = 10.0, **kw) -> tuple[SitlVehicle, LockstepClient]:
    """A vehicle armed in GUIDED and hovering ``alt`` m above home, its client streaming everything at 10 Hz."""
    v = SitlVehicle(HOME, np.random.default_rng(seed), tcp_port=0,
                    sensors=SensorConfig(fix_time_s=1.0, ekf_ready_s=3.0), **kw)
    c = LockstepClient(v)
    c.step()
    c.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_ALL, 10, 1)
    c.run(4.0)
    c.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
    c.step()
    assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
    assert c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt).result == 0
    c.run(12.0)
    assert abs(-v.truth().position_ned[2] - alt) < 1.0
    return v, c


def set_mode(c: LockstepClient, name: str) -> None:
    from sitl.autopilot import MODES

    c.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODES[name])
    ack = c.wait_type("COMMAND_ACK", 2.0, lambda m: m.command == M.MAV_CMD_DO_SET_MODE)
    assert ack is not None and ack.result == 0, ack


def param_set(c: LockstepClient, name: str, value: float) -> float:
    """PARAM_SET as a ground station sends it; returns the value of the PARAM_VALUE answer."""
    c.mav.param_set_send(1, 1, name.encode(), float(value), M.MAV_PARAM_TYPE_REAL32)
    pv = c.wait_type("PARAM_VALUE", 2.0, lambda m: m.param_id == name)
    assert pv is not None, f"no PARAM_VALUE for {name}"
    return pv.param_value


def north_m(lat_deg: float, v: SitlVehicle) -> float:
    """Metres north of home of a latitude (the flight model's flat-Earth radius)."""
    return math.radians(lat_deg - v.home[0]) * v.flight_model._k_north


def sample(c: LockstepClient, v: SitlVehicle, seconds: float, dt: float = 0.1) -> list:
    """Truth every ``dt`` over ``seconds``."""
    out = []
    end = c.t + seconds
    while c.t < end - 1e-9:
        c.step(dt)
        out.append(v.truth())
    return out
