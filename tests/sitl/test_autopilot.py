"""Control accuracy, modes and failsafes of the autopilot flying the JSBSim F450 (lockstep, no sockets)."""

import math

import numpy as np
import pytest

from sitl.autopilot import ACCEPTED, FAILED, MissionItem, Params
from sitl.flight_model import BatteryConfig, Wind
from sitl.sensors import SensorConfig
from sitl.vehicle import SitlVehicle

HOME = (45.4642, 9.19, 120.0)


def vehicle(seed=1, sensors=None, **kw):
    return SitlVehicle(HOME, np.random.default_rng(seed), tcp_port=None,
                       sensors=sensors or SensorConfig.ideal(ekf_ready_s=2.0), **kw)


def airborne(v, alt=25.0, t_climb=20.0):
    ap = v.autopilot
    v.advance_to(3.0)
    assert ap.set_mode("GUIDED")[0] == ACCEPTED
    assert ap.arm()[0] == ACCEPTED
    assert ap.takeoff(alt)[0] == ACCEPTED
    v.advance_to(v.time + t_climb)
    return ap


def test_reaches_a_position_target_within_half_a_metre_and_holds_altitude():
    v = vehicle()
    ap = airborne(v)
    assert -v.truth().position_ned[2] == pytest.approx(25.0, abs=0.3)
    ap.goto(80.0, -50.0, -25.0)
    speeds, alts = [], []
    t_end = v.time + 40.0
    while v.time < t_end:
        v.advance_to(v.time + 0.1)
        tr = v.truth()
        speeds.append(math.hypot(*tr.velocity_ned[:2]))
        alts.append(-tr.position_ned[2])
    tr = v.truth()
    assert math.hypot(tr.position_ned[0] - 80.0, tr.position_ned[1] + 50.0) < 0.5
    assert max(abs(a - 25.0) for a in alts) < 0.3  # altitude held during the whole leg
    assert max(speeds) <= ap.params["WPNAV_SPEED"] / 100.0 + 0.3  # WPNAV_SPEED respected
    assert max(speeds) > 4.0
    # station keeping: 10 s of hover stays within 0.5 m
    errs = []
    for _ in range(50):
        v.advance_to(v.time + 0.2)
        p = v.truth().position_ned
        errs.append(math.hypot(p[0] - 80.0, p[1] + 50.0))
    assert max(errs) < 0.5


def test_holds_position_in_steady_wind_and_light_turbulence():
    v = vehicle(wind=Wind(north_mps=5.0, east_mps=2.0, turbulence="light", turbulence_wind_20ft_mps=5.0))
    ap = airborne(v)
    ap.goto(0.0, 0.0, -25.0)
    v.advance_to(v.time + 15.0)
    errs = []
    for _ in range(40):
        v.advance_to(v.time + 0.25)
        p = v.truth().position_ned
        errs.append(math.hypot(p[0], p[1]))
    assert max(errs) < 2.0
    roll, pitch = v.truth().roll, v.truth().pitch
    assert math.hypot(roll, pitch) > math.radians(1.0)  # leaning into the wind


def test_rtl_climbs_returns_lands_and_disarms():
    v = vehicle(params={"RTL_ALT": 3000})
    ap = airborne(v, alt=10.0, t_climb=10.0)
    ap.goto(60.0, 0.0, -10.0)
    v.advance_to(v.time + 20.0)
    assert ap.set_mode("RTL")[0] == ACCEPTED
    max_alt = 0.0
    while ap.armed and v.time < 200:
        v.advance_to(v.time + 0.5)
        max_alt = max(max_alt, -v.truth().position_ned[2])
    assert max_alt == pytest.approx(30.0, abs=0.7)  # RTL_ALT 30 m
    tr = v.truth()
    assert not tr.armed and tr.on_ground
    assert math.hypot(*tr.position_ned[:2]) < 1.0


def test_auto_mission_visits_waypoints_and_lands():
    v = vehicle()
    ap = v.autopilot
    lat, lon, _ = HOME

    def wp(seq, cmd, dn=0.0, de=0.0, alt=20.0, p1=0.0):
        la, lo, _ = ap.global_of(dn, de, 0.0)
        return MissionItem(seq, 3, cmd, 0, 1, p1, 0, 0, 0, int(la * 1e7), int(lo * 1e7), alt)

    ap.mission = [wp(0, 16, alt=0), wp(1, 22, alt=20), wp(2, 16, 40, 0), wp(3, 16, 40, 40, p1=2), wp(4, 21)]
    ap.mission_seq = 1
    v.advance_to(3.0)
    assert ap.set_mode("GUIDED")[0] == ACCEPTED and ap.arm()[0] == ACCEPTED
    assert ap.set_mode("AUTO")[0] == ACCEPTED
    path = []
    while ap.armed and v.time < 150:
        v.advance_to(v.time + 0.2)
        path.append(v.truth().position_ned)
    reached = [h[2] for h in ap.history if h[1] == "mission_reached"]
    assert reached == [1, 2, 3, 4]
    assert min(math.hypot(p[0] - 40, p[1] - 40) for p in path) < 2.0
    tr = v.truth()
    assert tr.on_ground and not tr.armed and math.hypot(tr.position_ned[0] - 0, tr.position_ned[1] - 0) < 2.0


def test_arming_refused_until_position_estimate_then_auto_disarm():
    v = vehicle(sensors=SensorConfig(ekf_ready_s=8.0))
    ap = v.autopilot
    v.advance_to(5.0)
    assert ap.set_mode("GUIDED")[0] == ACCEPTED  # ArduCopter takes any mode while disarmed
    ap.events.clear()
    res, text = ap.arm()
    # AP_Arming::arm runs the pre-arm checks with the "Arm: " prefix, at MAV_SEVERITY_CRITICAL
    assert res == FAILED and text is None
    assert ("statustext", 2, "Arm: Need Position Estimate") in ap.events
    assert ap.prearm_failure() == "PreArm: Need Position Estimate"  # as reported while disarmed
    v.advance_to(9.0)
    assert ap.ekf_ok and ap.prearm_failure() is None
    assert ap.arm()[0] == ACCEPTED
    v.advance_to(v.time + 9.0)
    assert ap.armed
    v.advance_to(v.time + 2.0)  # DISARM_DELAY 10 s without take-off
    assert not ap.armed
    res, _ = ap.set_mode("RTL")
    assert res == ACCEPTED and ap.arm()[0] == FAILED  # RTL is not armable
    assert ("statustext", 2, "Arm: RTL mode not armable") in ap.events  # AP_Arming_Copter::arm_checks


def test_low_battery_failsafe_returns_home():
    batt = BatteryConfig(capacity_mah=5000, initial_remaining=0.22)
    # ArduCopter's BATT_FS_LOW_ACT default is 0 (warn only): the field team's RTL is set explicitly
    v = vehicle(battery=batt, params={"BATT_LOW_VOLT": 14.6, "BATT_CRT_VOLT": 0, "BATT_ARM_VOLT": 14.0,
                                      "BATT_FS_LOW_ACT": 2})
    ap = airborne(v, alt=15.0, t_climb=12.0)
    ap.goto(30.0, 0.0, -15.0)
    t0 = v.time
    while ap.mode == "GUIDED" and v.time < t0 + 200:
        v.advance_to(v.time + 1.0)
    assert ap.mode == "RTL" and ap.fs_batt_low
    texts = [h[2] for h in ap.history if h[1] == "statustext"]
    assert any(t.startswith("Battery 1 is low") for t in texts)
    while ap.armed and v.time < t0 + 400:
        v.advance_to(v.time + 1.0)
    assert not ap.armed and math.hypot(*v.truth().position_ned[:2]) < 1.5


def test_gcs_heartbeat_loss_triggers_rtl():
    v = vehicle(params={"FS_GCS_ENABLE": 1, "FS_GCS_TIMEOUT": 5})
    ap = airborne(v, alt=10.0, t_climb=10.0)
    ap.set_gcs_heartbeat()  # SYSID_MYGCS was seen once ...
    v.advance_to(v.time + 4.0)
    assert ap.mode == "GUIDED"
    v.advance_to(v.time + 2.0)  # ... and is silent for more than FS_GCS_TIMEOUT
    assert ap.mode == "RTL" and ap.fs_gcs


def test_params_refuse_unknown_and_out_of_range():
    p = Params()
    assert p.set("WPNAV_SPEED", 600) == (True, "")
    assert p.set("WPNAV_SPEED", 1e6)[0] is False
    assert p.set("NOT_A_PARAM", 1)[0] is False
    assert p.set("SR0_POSITION", 3)[0] and p["MAV1_POSITION"] == 3  # 4.7's name is an alias
    assert p.set("MAV_GCS_SYSID", 42)[0] and p["SYSID_MYGCS"] == 42
    with pytest.raises(ValueError, match="ANGLE_MAX"):
        Params({"ANGLE_MAX": 99999})


def test_brake_stops_and_loiter_holds():
    v = vehicle()
    ap = airborne(v, alt=12.0, t_climb=10.0)
    ap.goto(200.0, 0.0, -12.0)
    v.advance_to(v.time + 10.0)
    assert v.truth().velocity_ned[0] > 4.5
    assert ap.set_mode("BRAKE")[0] == ACCEPTED
    n0, v0 = v.truth().position_ned[0], v.truth().velocity_ned[0]
    v.advance_to(v.time + 6.0)
    tr = v.truth()
    assert math.hypot(*tr.velocity_ned[:2]) < 0.3
    stop = v0**2 / (2 * 2 * ap.params["WPNAV_ACCEL"] / 100.0)  # BRAKE decelerates at twice WPNAV_ACCEL
    assert stop * 0.7 < tr.position_ned[0] - n0 < stop + 4.0  # stops ahead, holds there (no return)
    assert ap.set_mode("LOITER")[0] == ACCEPTED
    p0 = v.truth().position_ned
    v.advance_to(v.time + 10.0)
    p1 = v.truth().position_ned
    assert math.dist(p0, p1) < 0.5
    assert ap.set_mode("ALT_HOLD")[0] == ACCEPTED  # accepted for RC-less rehearsal: holds altitude
    v.advance_to(v.time + 5.0)
    assert abs(-v.truth().position_ned[2] - 12.0) < 0.3
    assert ap.set_mode("CIRCLE")[0] == 3  # not implemented: MAV_RESULT_UNSUPPORTED


@pytest.mark.parametrize("cells", [3, 6])
def test_other_packs_fly_with_matching_battery_thresholds(cells):
    v = vehicle(battery=BatteryConfig(cells=cells, capacity_mah=4000))
    assert v.params["BATT_LOW_VOLT"] == pytest.approx(3.5 * cells) and v.params["BATT_CAPACITY"] == 4000
    airborne(v, alt=8.0, t_climb=8.0)
    assert -v.truth().position_ned[2] == pytest.approx(8.0, abs=0.3)
    assert not v.autopilot.fs_batt_low


def test_lands_upright_near_home_in_wind_and_moderate_turbulence():
    v = vehicle(seed=4, wind=Wind(north_mps=6.4, east_mps=4.8, turbulence="moderate", turbulence_wind_20ft_mps=8.0))
    ap = airborne(v, alt=20.0, t_climb=15.0)
    ap.goto(-60.0, 40.0, -20.0)
    v.advance_to(v.time + 25.0)
    assert ap.set_mode("RTL")[0] == ACCEPTED
    while ap.armed and v.time < 250:
        v.advance_to(v.time + 1.0)
    v.advance_to(v.time + 3.0)
    tr = v.truth()
    assert not tr.armed and tr.on_ground
    assert abs(tr.roll) < 0.2 and abs(tr.pitch) < 0.2  # did not tip over on touchdown
    assert math.hypot(*tr.position_ned[:2]) < 2.0
