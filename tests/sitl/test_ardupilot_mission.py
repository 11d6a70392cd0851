"""The onboard mission end to end on ``ci_smoke`` with the real autopilot: arducopter flies, all UEs are found.

Needs ``ARDUCOPTER=/path/to/arducopter``; skipped otherwise. The scenario schema has no autopilot switch yet
(the harness owns it), so this test hands the world an :class:`sitl.ardupilot.vehicle.ArduPilotVehicle` built
from the scenario exactly as ``tools.world.build_vehicle`` builds the built-in one.
"""

from __future__ import annotations

import os

import pytest

from sitl.ardupilot.launcher import ARDUCOPTER_ENV

pytestmark = [
    pytest.mark.arducopter,
    pytest.mark.slow,
    pytest.mark.skipif(not os.environ.get(ARDUCOPTER_ENV),
                       reason=f"no arducopter SITL binary: set {ARDUCOPTER_ENV}=/path/to/arducopter to fly this"),
]


def test_ci_smoke_with_arducopter_finds_every_ue(tmp_path, monkeypatch):
    from sitl.ardupilot.vehicle import ArduPilotVehicle
    from sitl.flight_model import BatteryConfig, Wind
    from tools import runner, world
    from tools.scenario import load

    built = []

    def build_ardupilot_vehicle(scenario, rng, *, tcp_port=0, on_mavlink=None):
        vn, ve = world.wind_ned(scenario)
        w = scenario.wind
        wind = Wind(north_mps=vn, east_mps=ve, turbulence=w.turbulence, turbulence_wind_20ft_mps=w.speed_ms)
        b = scenario.uav.battery
        battery = BatteryConfig(cells=b.cells, capacity_mah=b.capacity_mah, initial_remaining=b.charge)
        vehicle = ArduPilotVehicle(world.home_geodetic(scenario), rng, wind=wind, battery=battery, instance=None,
                                   on_mavlink=on_mavlink, workdir=tmp_path / "arducopter")
        built.append(vehicle)
        return vehicle

    monkeypatch.setattr(world, "build_vehicle", build_ardupilot_vehicle)
    result = runner.run(load("ci_smoke"), tmp_path / "run", progress=False)
    assert built and built[0].isolation
    summary = result.summary
    assert [u["id"] for u in summary["ues"] if not u["found"]] == [], summary
    assert all(u["identified"] for u in summary["ues"]), summary
