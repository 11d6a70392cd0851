"""RC_CHANNELS_OVERRIDE and MANUAL_CONTROL from pymavlink fly the built-in vehicle in LOITER and ALT_HOLD."""

import math

import numpy as np
import pytest

from sitl.pilot_input import climb_rate, throttle_control_in

from .hover import hovering, param_set, sample, set_mode

IGNORE = 65535


@pytest.fixture
def hover():
    v, c = hovering()
    yield v, c
    c.close()
    v.close()


def override(c, **ch):
    """RC_CHANNELS_OVERRIDE with channels given as ch1=..., the rest left alone (UINT16_MAX)."""
    vals = [ch.get(f"ch{i}", IGNORE) for i in range(1, 19)]
    for i in range(8, 18):
        vals[i] = ch.get(f"ch{i + 1}", 0)  # channels 9..18: 0 means "unchanged"
    c.mav.rc_channels_override_send(1, 1, *vals)


def test_stick_laws_follow_arducopter():
    assert throttle_control_in(1130) == 0.0 and throttle_control_in(1900) == 1000.0
    assert throttle_control_in(1500) == pytest.approx(480.5, abs=0.1)
    # THR_DZ 100 around mid-stick 500, PILOT_SPEED_UP at full stick, PILOT_SPEED_DN at zero stick
    assert climb_rate(480.5, 2.5, 1.5, 100) == 0.0
    assert climb_rate(1000.0, 2.5, 1.5, 100) == pytest.approx(2.5)
    assert climb_rate(800.0, 2.5, 1.5, 100) == pytest.approx(2.5 * 200 / 400)
    assert climb_rate(0.0, 2.5, 1.5, 100) == pytest.approx(-1.5)


def test_pitch_forward_in_loiter_flies_north_at_most_loit_speed(hover):
    v, c = hover
    set_mode(c, "LOITER")
    assert param_set(c, "LOIT_SPEED", 500) == 500
    e0 = v.truth().position_ned[1]
    tr = []
    for _ in range(10):  # a GCS repeats its override (here every 0.5 s)
        override(c, ch2=1100)  # pitch stick fully forward
        tr += sample(c, v, 0.5)
    speeds = [t.velocity_ned[0] for t in tr]
    assert max(speeds) <= 5.0 + 0.3 and np.mean(speeds[-10:]) > 4.5
    assert tr[-1].position_ned[0] > 15.0 and abs(tr[-1].position_ned[1] - e0) < 1.0
    assert np.mean([t.pitch for t in tr[:10]]) < math.radians(-5.0)  # nose down to go
    c.inbox.clear()
    rc = c.wait_type("RC_CHANNELS", 1.0)
    assert rc.chan2_raw == 1100


def test_override_times_out_after_rc_override_time_and_loiter_stops(hover):
    v, c = hover
    set_mode(c, "LOITER")
    override(c, ch2=1300)
    c.step()
    t_last = c.t
    c.inbox.clear()
    rc = c.wait_type("RC_CHANNELS", 4.0, lambda m: m.chancount == 0)  # back to no RC input
    assert rc is not None and 2.9 <= c.t - t_last <= 3.4  # RC_OVERRIDE_TIME 3 s
    moving = math.hypot(*v.truth().velocity_ned[:2])
    assert moving > 2.0
    tr = sample(c, v, 8.0)
    assert math.hypot(*tr[-1].velocity_ned[:2]) < 0.3  # braked and holds
    assert abs(tr[-1].position_ned[0] - tr[-20].position_ned[0]) < 0.5


def test_throttle_up_in_alt_hold_climbs_at_pilot_speed_up(hover):
    v, c = hover
    set_mode(c, "ALT_HOLD")
    tr = []
    for _ in range(8):
        override(c, ch3=1900)
        tr += sample(c, v, 0.5)
    climb = -np.mean([t.velocity_ned[2] for t in tr[-20:]])
    assert climb == pytest.approx(2.5, abs=0.15)  # PILOT_SPEED_UP 250 cm/s
    override(c, ch3=1500)  # back to mid-stick: hold the altitude reached
    c.run(3.0)
    alt = -v.truth().position_ned[2]
    c.run(3.0)
    assert abs(-v.truth().position_ned[2] - alt) < 0.3


def test_roll_stick_in_alt_hold_is_a_lean_angle(hover):
    v, c = hover
    set_mode(c, "ALT_HOLD")
    tr = []
    for _ in range(4):
        override(c, ch1=1700)
        tr += sample(c, v, 0.5)
    expect = (1700 - 1520) / (1900 - 1520) * 30.0  # stick beyond the 20 us dead zone × ANGLE_MAX 30°
    assert math.degrees(np.mean([t.roll for t in tr[-10:]])) == pytest.approx(expect, abs=1.0)
    assert tr[-1].velocity_ned[1] > 2.0  # rolled right at heading north: accelerates east


def test_yaw_stick_is_a_yaw_rate(hover):
    v, c = hover
    set_mode(c, "LOITER")
    override(c, ch4=1600)
    tr = sample(c, v, 1.0)
    rate = math.degrees(np.mean([t.angular_rates[2] for t in tr[-5:]]))
    assert rate == pytest.approx((1600 - 1520) / 380 * 202.5, rel=0.1)  # PILOT_Y_RATE at full stick


def test_manual_control_moves_the_vehicle_and_only_from_our_gcs(hover):
    v, c = hover
    set_mode(c, "LOITER")
    param_set(c, "LOIT_SPEED", 500)
    c.mav.manual_control_send(2, 1000, 0, 500, 0, 0)  # another target: ignored
    c.run(1.0)
    assert abs(v.truth().velocity_ned[0]) < 0.3
    for _ in range(6):
        c.mav.manual_control_send(1, 1000, 0, 500, 0, 0)  # x +1000: stick forward
        c.run(0.5)
    c.inbox.clear()
    rc = c.wait_type("RC_CHANNELS", 1.0)
    assert rc.chan2_raw == 1100 and rc.chan1_raw == 1500 and rc.chan3_raw == 1500
    assert v.truth().velocity_ned[0] > 3.0


def test_override_from_another_system_is_ignored(hover):
    v, c = hover
    set_mode(c, "LOITER")
    from .helpers import LockstepClient

    other = LockstepClient(v, source_system=42, heartbeat=False)
    try:
        override(other, ch2=1100)
        c.run(2.0)
        assert abs(v.truth().velocity_ned[0]) < 0.3
        assert v.autopilot.pilot.channels(v.time) is None
    finally:
        other.close()


def test_pilot_takes_off_and_lands_in_alt_hold():
    import numpy as np

    from sitl.sensors import SensorConfig
    from sitl.vehicle import SitlVehicle

    from .helpers import HOME, LockstepClient

    v = SitlVehicle(HOME, np.random.default_rng(2), tcp_port=0, sensors=SensorConfig(fix_time_s=1.0,
                                                                                     ekf_ready_s=3.0))
    c = LockstepClient(v)
    try:
        c.run(4.0)
        set_mode(c, "ALT_HOLD")
        assert c.command(400, 1).result == 0  # MAV_CMD_COMPONENT_ARM_DISARM
        c.run(1.0)
        assert v.truth().on_ground
        for _ in range(8):
            override(c, ch3=1800)  # throttle up: take off and climb
            c.run(0.5)
        assert -v.truth().position_ned[2] > 3.0 and v.truth().velocity_ned[2] < -1.0
        for _ in range(30):
            override(c, ch3=1150)  # throttle down: descend to the ground, the land detector disarms
            c.run(0.5)
            if not v.autopilot.armed:
                break
        assert v.truth().on_ground and not v.autopilot.armed
    finally:
        c.close()
        v.close()
