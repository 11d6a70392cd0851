"""A real, independent client: MAVSDK 4.x flies the SITL vehicle (paced at a speed-up) over TCP.

connect → wait for a position → arm → take off to 25 m → two points → RTL → land → disarm.
The vehicle carries stream-rate parameters (MAV1_*) as a configured ArduCopter would; MAVSDK's 1 Hz (wall)
heartbeat is 15 simulated seconds apart at this speed-up, so FS_GCS_TIMEOUT is raised.
"""

import math
import threading
import time

import numpy as np
import pytest

from sitl.clock import SimClock
from sitl.vehicle import SitlVehicle

from .helpers import HOME

mavsdk = pytest.importorskip("mavsdk")

pytestmark = [pytest.mark.external, pytest.mark.slow]

SPEEDUP = 15.0
PARAMS = {"FS_GCS_TIMEOUT": 120, "MAV1_EXT_STAT": 2, "MAV1_POSITION": 5, "MAV1_EXTRA1": 4, "MAV1_EXTRA2": 4,
          "MAV1_EXTRA3": 2, "RTL_ALT": 2500}


def wait_for(pred, wall_s: float, poll: float = 0.05):
    end = time.monotonic() + wall_s
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(poll)
    return None


def test_mavsdk_flies_takeoff_two_points_rtl_land():
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.telemetry import Telemetry

    v = SitlVehicle(HOME, np.random.default_rng(21), tcp_port=0, params=PARAMS)
    stop = threading.Event()
    errors = []

    def fly():
        clock = SimClock(speedup=SPEEDUP)
        try:
            while not stop.is_set():
                v.advance_to(clock.next_tick())
        except Exception as exc:  # surfaced by the assertion below
            errors.append(exc)

    th = threading.Thread(target=fly, daemon=True)
    th.start()
    drone = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        port = v.addresses["tcp"][1]
        assert int(drone.add_any_connection(f"tcpout://127.0.0.1:{port}")) == 0  # SUCCESS
        system = drone.first_autopilot(10.0)
        assert system is not None
        tel, act = Telemetry(system), Action(system)
        health = wait_for(lambda: (lambda h: h if h.is_global_position_ok and h.is_home_position_ok
                                   and h.is_armable else None)(tel.health()), 20.0)
        assert health is not None
        home = tel.home()
        assert home.latitude_deg == pytest.approx(HOME[0], abs=1e-4)
        act.set_takeoff_altitude(25.0)
        act.arm()
        assert wait_for(tel.armed, 3.0)
        act.takeoff()
        assert wait_for(lambda: tel.position().relative_altitude_m > 24.5, 30.0)
        assert tel.in_air()
        # two points: 40 m north, then 40 m north-east of home, at 25 m
        pts = [(home.latitude_deg + 40 / 111_132.0, home.longitude_deg),
               (home.latitude_deg + 40 / 111_132.0, home.longitude_deg + 40 / (111_320.0 * math.cos(
                   math.radians(home.latitude_deg))))]
        for lat, lon in pts:
            act.goto_location(lat, lon, home.absolute_altitude_m + 25.0, 0.0)

            def there(lat=lat, lon=lon):
                p = tel.position()
                dn = (p.latitude_deg - lat) * 111_132.0
                de = (p.longitude_deg - lon) * 111_320.0 * math.cos(math.radians(lat))
                return math.hypot(dn, de) < 1.0 and abs(p.relative_altitude_m - 25.0) < 0.5
            assert wait_for(there, 30.0), tel.position()
        act.return_to_launch()
        assert wait_for(lambda: not tel.armed(), 60.0)
        p = tel.position()
        assert abs(p.relative_altitude_m) < 0.5
        tr = v.truth()
        assert tr.on_ground and not tr.armed and math.hypot(*tr.position_ned[:2]) < 1.5
        assert not errors
    finally:
        stop.set()
        th.join(5.0)
        drone.destroy() if hasattr(drone, "destroy") else None
        v.close()
