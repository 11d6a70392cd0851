"""The JSBSim F450: loads cleanly, matches its mass, propeller and battery formulas, and falls like a body."""

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from sitl.flight_model import FT, LBF, BatteryConfig, FlightModel, Wind, cell_ocv

HOME = (45.4642, 9.19, 120.0)


def _load_output(code: str) -> str:
    env = dict(os.environ, JSBSIM_DEBUG="0")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 0, r.stderr
    return r.stdout + r.stderr


def test_loads_without_version_or_tie_warnings_unlike_the_wheels_f450():
    ours = _load_output("from sitl.flight_model import FlightModel; FlightModel((45.0, 9.0, 100.0))")
    wheel = _load_output("import jsbsim; f = jsbsim.FGFDMExec(None); f.load_model('F450'); f.run_ic()")
    for text in ("INCOMPATIBLE CFG", "Failed to tie"):
        assert text in wheel  # the check can fail: the wheel's model does print them
        assert text not in ours
    assert ours.strip() == ""


def test_mass_inertia_and_rest_on_legs():
    fm = FlightModel(HOME)
    mass = fm.fdm["inertia/weight-lbs"] * LBF / 9.80665
    assert 1.6 <= mass <= 1.8
    ixx = fm.fdm["inertia/ixx-slugs_ft2"] * 1.3558179483314
    izz = fm.fdm["inertia/izz-slugs_ft2"] * 1.3558179483314
    assert 0.01 < ixx < 0.03 and izz > ixx
    for _ in range(400):
        fm.step((0, 0, 0, 0))
    s = fm.state()
    assert s.on_ground and abs(s.position_ned[2]) < 0.01  # home is the resting CG
    assert abs(s.specific_force_body[2] + 9.80) < 0.05  # accelerometer reads -g at rest


def test_thrust_follows_the_propeller_table():
    """Steady static thrust equals C_T(0) rho n^2 D^4 of engine/f450_prop.xml."""
    fm = FlightModel(HOME)
    for _ in range(1200):
        fm.step((0.45, 0.45, 0.45, 0.45))  # below hover: stays on the ground, J = 0
    f = fm.fdm
    rho = f["atmosphere/rho-slugs_ft3"] * 515.378818
    n = f["propulsion/engine[0]/propeller-rpm"] / 60.0
    d = 9.4 * 0.0254
    thrust = f["propulsion/engine[0]/thrust-lbs"] * LBF
    assert thrust == pytest.approx(0.105 * rho * n**2 * d**4, rel=0.02)
    assert fm.state().on_ground


def test_hover_throttle_is_about_half_and_climbs_above():
    fm = FlightModel(HOME)
    for _ in range(2000):
        fm.step((0.62, 0.62, 0.62, 0.62))
    s = fm.state()
    assert not s.on_ground and s.velocity_ned[2] < -1.0  # climbing
    fm.reset()
    for _ in range(2000):
        fm.step((0.40, 0.40, 0.40, 0.40))
    assert fm.state().on_ground


def test_free_fall_accelerates_at_g_minus_drag():
    fm = FlightModel(HOME)
    for _ in range(2400):
        fm.step((0.7, 0.7, 0.7, 0.7))  # climb
    while fm.state().velocity_ned[2] < 3.0:  # motors off until falling at 3 m/s
        fm.step((0, 0, 0, 0))
    accels = []
    for _ in range(3):
        v1 = fm.state().velocity_ned[2]
        for _ in range(100):
            fm.step((0, 0, 0, 0))
        accels.append((fm.state().velocity_ned[2] - v1) / 0.25)
    assert all(6.0 < a < 9.81 for a in accels)  # gravity less body drag
    assert accels[0] > accels[-1]  # drag grows with speed


def test_battery_sags_under_load_and_drains():
    cfg = BatteryConfig(capacity_mah=5000, r0_ohm=0.04)
    fm = FlightModel(HOME, battery=cfg)
    rest = fm.battery.voltage
    assert rest == pytest.approx(4 * cell_ocv(1.0))
    for _ in range(4000):
        fm.step((0.7, 0.7, 0.7, 0.7))
    b = fm.battery
    assert b.current > 10.0
    assert b.voltage < 4 * cell_ocv(b.soc) - b.current * cfg.r0_ohm + 1e-9  # ohmic plus polarisation sag
    assert b.consumed_mah == pytest.approx(b.current * 10.0 / 3.6, rel=0.35)
    assert b.soc < 1.0


def test_wind_and_turbulence_are_seeded():
    w = Wind(north_mps=4.0, east_mps=-2.0, turbulence="moderate", turbulence_wind_20ft_mps=6.0)

    def run(seed):
        fm = FlightModel(HOME, np.random.default_rng(seed), wind=w)
        out = []
        for _ in range(800):
            fm.step((0, 0, 0, 0))
            out.append(fm.state().wind_ned if len(out) % 100 == 0 else None)
        return [x for x in out if x], fm.state().wind_ned

    a, b, c = run(1), run(1), run(2)
    assert a == b
    assert a != c
    mean_n = np.mean([x[0] for x in a[0]])
    assert mean_n == pytest.approx(4.0, abs=2.5)


def test_config_ranges_are_checked():
    with pytest.raises(ValueError, match="turbulence"):
        Wind(turbulence="hurricane")
    with pytest.raises(ValueError, match="cells"):
        BatteryConfig(cells=12)
    with pytest.raises(ValueError, match="home"):
        FlightModel((95.0, 0.0, 0.0))


def test_fast_ned_matches_pymap3d():
    fm = FlightModel(HOME)
    lat, lon = math.radians(HOME[0] + 0.01), math.radians(HOME[1] + 0.01)
    import pymap3d

    n, e, _ = fm.local_ned(lat, lon, fm.home[2])
    n2, e2, _ = pymap3d.geodetic2ned(HOME[0] + 0.01, HOME[1] + 0.01, fm.home[2], *fm.home)
    assert math.hypot(n - n2, e - e2) < 1e-3 * math.hypot(n2, e2)  # ~1.1 km north, 0.8 km east
    assert FT == 0.3048
