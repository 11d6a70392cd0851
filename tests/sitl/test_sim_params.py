"""ArduPilot SITL's SIM_* faults on the built-in vehicle, set by PARAM_SET from pymavlink, checked physically."""

import math

import numpy as np
import pytest

from sitl.autopilot import PARAM_SPECS
from sitl.flight_model import BatteryConfig, cell_ocv
from sitl.sim_params import SIM_PARAM_SPECS, sim_wind_ned, wind_profile_speed

from .hover import M, hovering, north_m, param_set, sample, set_mode

DEG_PER_M_NORTH = None  # computed from the vehicle's own radius in each test


@pytest.fixture
def hover():
    v, c = hovering()
    yield v, c
    c.close()
    v.close()


def test_table_has_ardupilot_names_defaults_and_a_gcs_reads_them():
    # libraries/SITL/SITL.cpp and SIM_GPS.cpp defaults
    expect = {"SIM_GPS1_ENABLE": 1, "SIM_GPS1_NUMSATS": 10, "SIM_GPS1_GLTCH_X": 0, "SIM_ENGINE_MUL": 0,
              "SIM_ENGINE_FAIL": 0, "SIM_WIND_SPD": 0, "SIM_WIND_DIR": 180, "SIM_WIND_TURB": 0, "SIM_WIND_TC": 5,
              "SIM_WIND_DIR_Z": 0, "SIM_WIND_T": 0, "SIM_WIND_T_ALT": 60, "SIM_WIND_T_COEF": 0.01,
              "SIM_RC_FAIL": 0}
    for name, default in expect.items():
        assert SIM_PARAM_SPECS[name].default == default, name
        assert name not in PARAM_SPECS  # SITL's, not ArduCopter's: each vehicle adds them (extra_specs)
    assert SIM_PARAM_SPECS["SIM_ENGINE_FAIL"].integer and not SIM_PARAM_SPECS["SIM_ENGINE_MUL"].integer
    # the pack of this vehicle stands in for ArduPilot's 3S default (SIM_BATT_VOLTAGE "clipped to the model's max")
    from sitl.vehicle import SitlVehicle

    from .helpers import HOME, LockstepClient

    v = SitlVehicle(HOME, np.random.default_rng(1), tcp_port=0, battery=BatteryConfig(initial_remaining=0.8))
    c = LockstepClient(v)
    try:
        c.step()
        c.mav.param_request_read_send(1, 1, b"SIM_BATT_VOLTAGE", -1)
        pv = c.wait_type("PARAM_VALUE", 2.0, lambda m: m.param_id == "SIM_BATT_VOLTAGE")
        assert pv.param_value == pytest.approx(4 * cell_ocv(0.8), abs=1e-3)
        assert v.params["SIM_BATT_CAP_AH"] == pytest.approx(5.0)
        assert param_set(c, "SIM_WIND_SPD", 99) == 0  # out of range: refused, the value it holds comes back
    finally:
        c.close()
        v.close()


def test_wind_formulas_follow_ardupilot():
    # from the north (0 deg) the air moves south; DIR_Z 90 is a pure updraft (NED down negative)
    assert sim_wind_ned(8.0, 0.0, 0.0) == pytest.approx((-8.0, 0.0, 0.0), abs=1e-12)
    assert sim_wind_ned(8.0, 90.0, 0.0) == pytest.approx((0.0, -8.0, 0.0), abs=1e-12)
    assert sim_wind_ned(3.0, 0.0, 90.0) == pytest.approx((0.0, 0.0, -3.0), abs=1e-12)
    assert wind_profile_speed(8.0, 15.0, 0, 60.0, 0.01) == pytest.approx(8.0 * math.sqrt(15.0 / 60.0))
    assert wind_profile_speed(8.0, 80.0, 0, 60.0, 0.01) == 8.0
    assert wind_profile_speed(8.0, 10.0, 2, 60.0, 0.01) == pytest.approx(8.0 - 0.5)
    assert wind_profile_speed(8.0, 1.0, 1, 60.0, 0.01) == 8.0


def test_gps_disabled_drops_the_fix_within_a_second_then_the_ekf_stops_aiding(hover):
    v, c = hover
    set_mode(c, "LOITER")
    assert param_set(c, "SIM_GPS1_ENABLE", 0) == 0
    t0 = c.t
    gps = c.wait_type("GPS_RAW_INT", 1.0, lambda m: m.fix_type <= 1)
    assert gps is not None and c.t - t0 <= 1.0
    assert gps.satellites_visible == 3 and gps.lat == 0  # SITL's u-blox without lock: 3 satellites, no position
    assert v.sensors.gps_healthy is False
    ekf = c.wait_type("EKF_STATUS_REPORT", 1.0)
    assert ekf.flags & M.EKF_POS_HORIZ_ABS  # dead reckoning for a while
    txt = c.wait_type("STATUSTEXT", 9.0, lambda m: "stopped aiding" in m.text)
    assert txt is not None and 6.0 <= c.t - t0 <= 8.5  # EKF3: 7 s without position aiding
    ekf = c.wait_type("EKF_STATUS_REPORT", 1.0)
    assert not ekf.flags & M.EKF_POS_HORIZ_ABS
    sys_status = c.wait_type("SYS_STATUS", 1.0)
    assert not sys_status.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_GPS
    drift = math.hypot(*v.truth().position_ned[:2])
    assert drift > 0.5  # LOITER on a dead-reckoned estimate: the vehicle wanders
    assert param_set(c, "SIM_GPS1_ENABLE", 1) == 1
    assert c.wait_type("STATUSTEXT", 2.0, lambda m: "is using GPS" in m.text) is not None
    assert v.sensors.gps_healthy and c.wait_type("GPS_RAW_INT", 1.0, lambda m: m.fix_type == 3) is not None


def test_glitch_20m_north_moves_the_reported_position_not_the_truth(hover):
    v, c = hover
    set_mode(c, "LOITER")
    c.run(1.0)
    before = c.wait_type("GPS_RAW_INT", 1.0)
    n_truth0 = v.truth().position_ned[0]
    deg = math.degrees(20.0 / v.flight_model._k_north)  # SIM_GPS1_GLTCH_X is in degrees of latitude
    assert param_set(c, "SIM_GPS1_GLTCH_X", deg) == pytest.approx(deg, rel=1e-5)
    t0 = c.t
    after = c.wait_type("GPS_RAW_INT", 1.0, lambda m: m.time_usec / 1e6 > t0 + 0.05)
    jump = north_m(after.lat / 1e7, v) - north_m(before.lat / 1e7, v)
    assert jump == pytest.approx(20.0, abs=1.5)
    assert abs(v.truth().position_ned[0] - n_truth0) < 1.5
    # LOITER holds the (glitched) estimate: the real vehicle flies 20 m south
    c.run(12.0)
    assert v.truth().position_ned[0] - n_truth0 == pytest.approx(-20.0, abs=2.0)


def test_battery_voltage_and_capacity_drive_the_pack_model(hover):
    v, c = hover
    b = v.flight_model.battery
    v_before = c.wait_type("SYS_STATUS", 1.0).voltage_battery / 1000.0
    assert param_set(c, "SIM_BATT_VOLTAGE", 14.8) == pytest.approx(14.8)
    c.run(1.0)
    # resting voltage 14.8 V = 4 cells at 3.7 V; under load the pack sags by I·R0 + the polarisation voltage
    assert 4 * cell_ocv(b.soc) == pytest.approx(14.8, abs=0.02)
    expect = 4 * cell_ocv(b.soc) - b.current * b.cfg.r0_ohm - b.v1
    reported = c.wait_type("SYS_STATUS", 1.0).voltage_battery / 1000.0
    assert reported == pytest.approx(expect, abs=0.05) and reported < v_before - 1.0
    # a small capacity: the charge falls by the measured draw over the capacity
    assert param_set(c, "SIM_BATT_CAP_AH", 0.5) == pytest.approx(0.5)
    soc0, mah0 = b.soc, b.consumed_mah
    c.run(10.0)
    assert b.soc == pytest.approx(soc0 - (b.consumed_mah - mah0) / 500.0, abs=1e-3)
    assert soc0 - b.soc > 0.05  # ~15 A for 10 s out of 0.5 Ah


def test_engine_failure_with_mul_0_loses_control(hover):
    v, c = hover
    alt0 = -v.truth().position_ned[2]
    param_set(c, "SIM_ENGINE_MUL", 0)
    assert param_set(c, "SIM_ENGINE_FAIL", 1) == 1  # motor 1 (front right)
    tr = sample(c, v, 4.0)
    lost_alt = alt0 - min(-t.position_ned[2] for t in tr)
    worst_tilt = max(max(abs(t.roll), abs(t.pitch)) for t in tr)
    assert lost_alt > 5.0 and math.degrees(worst_tilt) > 45.0


def test_engine_at_80_percent_still_hovers(hover):
    v, c = hover
    alt0 = -v.truth().position_ned[2]
    param_set(c, "SIM_ENGINE_MUL", 0.8)
    param_set(c, "SIM_ENGINE_FAIL", 1)
    tr = sample(c, v, 8.0)
    assert max(abs(-t.position_ned[2] - alt0) for t in tr) < 1.5
    assert math.degrees(max(max(abs(t.roll), abs(t.pitch)) for t in tr)) < 15.0
    assert v.flight_model.motor_mul == pytest.approx((0.8, 1.0, 1.0, 1.0))


def test_wind_from_the_north_in_loiter_leans_north_and_holds(hover):
    v, c = hover
    set_mode(c, "LOITER")
    n0 = v.truth().position_ned[0]
    param_set(c, "SIM_WIND_T", 1)  # no altitude profile: the full 8 m/s at 10 m
    param_set(c, "SIM_WIND_DIR", 0)
    assert param_set(c, "SIM_WIND_SPD", 8) == 8
    tr = sample(c, v, 25.0)
    wind = v.flight_model.state().wind_ned
    assert wind[0] == pytest.approx(-8.0 * (1 - math.exp(-25.0 / 5.0)), abs=0.15) and abs(wind[1]) < 0.05
    assert min(t.position_ned[0] for t in tr) < n0 - 0.2  # pushed south first
    late = tr[-50:]
    assert np.mean([t.pitch for t in late]) < math.radians(-2.0)  # nose down into the wind (heading north)
    assert abs(np.mean([t.roll for t in late])) < math.radians(2.0)
    assert abs(late[-1].position_ned[0] - n0) < 2.0  # and LOITER holds its place


def test_wind_profile_and_turbulence(hover):
    v, c = hover
    param_set(c, "SIM_WIND_TC", 0)
    param_set(c, "SIM_WIND_DIR", 270)  # from the west: the air moves east
    param_set(c, "SIM_WIND_SPD", 6)
    c.run(0.5)
    alt = -v.truth().position_ned[2]
    assert v.flight_model.sim_wind_ned[1] == pytest.approx(6.0 * math.sqrt(alt / 60.0), abs=0.1)
    param_set(c, "SIM_WIND_TURB", 2)
    h = []
    for _ in range(200):
        c.step(0.05)
        h.append(v.flight_model._turb[0])
    assert np.std(h) == pytest.approx(2.0, rel=0.4)  # about SIM_WIND_TURB m/s, as SITL's filter gives


def test_rc_failure_shows_in_rc_channels(hover):
    v, c = hover
    assert param_set(c, "SIM_RC_FAIL", 2) == 2
    rc = c.wait_type("RC_CHANNELS", 1.0, lambda m: m.chancount > 0)
    assert rc.chancount == 16 and rc.chan3_raw == 950 and rc.chan1_raw == rc.chan2_raw == rc.chan4_raw == 1500
    pilot = v.autopilot.pilot
    assert pilot.radio_failsafe(v.time) and pilot.throttle_pwm(v.time) == 950 and not pilot.rc_failed(v.time)
    assert param_set(c, "SIM_RC_FAIL", 1) == 1
    rc = c.wait_type("RC_CHANNELS", 1.0, lambda m: m.chancount == 0)
    assert rc is not None and pilot.rc_failed(v.time) and pilot.radio_failsafe(v.time)
    assert param_set(c, "SIM_RC_FAIL", 0) == 0
    rc = c.wait_type("RC_CHANNELS", 1.0, lambda m: m.chancount == 16)
    assert rc.chan3_raw == 1500 and not pilot.radio_failsafe(v.time)


def test_set_param_is_a_param_set_and_every_gcs_hears_it(hover):
    v, c = hover
    ok, why = v.set_param("SIM_GPS1_ENABLE", 0)
    assert ok and why == ""
    pv = c.wait_type("PARAM_VALUE", 1.0, lambda m: m.param_id == "SIM_GPS1_ENABLE")
    assert pv is not None and pv.param_value == 0
    assert c.wait_type("GPS_RAW_INT", 1.0, lambda m: m.fix_type <= 1) is not None
    assert v.set_param("SIM_NOT_A_PARAM", 1) == (False, "unknown parameter")
    assert v.set_param("SIM_ENGINE_MUL", 2)[0] is False


def _scripted(seed):
    v, c = hovering(seed)
    try:
        v.set_param("SIM_WIND_TURB", 1.5)
        v.set_param("SIM_WIND_SPD", 4)
        v.set_param("SIM_GPS1_GLTCH_Y", 1e-4)
        c.run(3.0)
        v.set_param("SIM_ENGINE_MUL", 0.85)
        v.set_param("SIM_ENGINE_FAIL", 4)
        c.run(3.0)
        return v.truth()
    finally:
        c.close()
        v.close()


@pytest.mark.slow
def test_same_faults_at_the_same_times_give_the_same_flight():
    assert _scripted(3) == _scripted(3)


def test_motor_failure_ends_in_the_crash_check_disarm(hover):
    """A quad that lost a motor falls and tumbles; on the ground, upside down or on its side and at rest, ArduCopter's
    crash check (crash_check.cpp: lean > 15°, attitude error > 30°, filtered acceleration < 3 m/s², speed < 10 m/s,
    for 2 s) disarms it with "Crash: Disarming" at MAV_SEVERITY_EMERGENCY."""
    v, c = hover
    param_set(c, "SIM_ENGINE_MUL", 0)
    param_set(c, "SIM_ENGINE_FAIL", 1)
    texts = []
    t_end = v.time + 30.0
    while v.time < t_end and v.autopilot.armed:
        texts += [m for m in c.run(0.5) if m.get_type() == "STATUSTEXT"]
    crash = [m for m in texts if m.text.startswith("Crash: Disarming: AngErr=")]
    assert not v.autopilot.armed and crash, [m.text for m in texts]
    assert crash[0].severity == 0 and crash[0].text.endswith("<3.0")


def test_crash_check_off_keeps_the_motors_armed(hover):
    v, c = hover
    param_set(c, "FS_CRASH_CHECK", 0)
    param_set(c, "SIM_ENGINE_MUL", 0)
    param_set(c, "SIM_ENGINE_FAIL", 1)
    c.run(15.0)
    assert v.autopilot.armed and not v.autopilot.crash.crashed


def test_attitude_error_is_the_rotation_angle_between_attitudes():
    from sitl.crash_check import attitude_error_deg

    assert attitude_error_deg((0.0, 0.0, 0.0), (0.5, 0.0, 0.0)) == pytest.approx(math.degrees(0.5))
    assert attitude_error_deg((0.0, 0.0, 3.0), (0.0, 0.0, -3.0)) == pytest.approx(math.degrees(2 * math.pi - 6.0))
    # upside down about roll: 180° whatever the yaw target
    assert attitude_error_deg((0.0, 0.0, 1.0), (math.pi, 0.0, 1.0)) == pytest.approx(180.0)
