"""sitl.failsafe: ArduCopter's GCS, battery, EKF/GNSS, radio and fence failsafes of the built-in autopilot.

GCS and fence cases run with pymavlink over TCP (free port) as a ground station would see them; the others
drive the autopilot in lockstep and read its STATUSTEXT events.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink import mavutil

from sitl.autopilot import ACCEPTED, FAILED
from sitl.flight_model import BatteryConfig
from sitl.sensors import SensorConfig
from sitl.vehicle import SitlVehicle
from tests.sitl.helpers import HOME, LockstepClient

M = mavutil.mavlink
GEOFENCE = M.MAV_SYS_STATUS_GEOFENCE


def vehicle(tcp=False, **kw):
    kw.setdefault("sensors", SensorConfig.ideal(ekf_ready_s=2.0))
    return SitlVehicle(HOME, np.random.default_rng(5), tcp_port=0 if tcp else None, **kw)


def airborne(v, alt=10.0, t_climb=10.0):
    ap = v.autopilot
    v.advance_to(max(v.time, 3.0))
    assert ap.set_mode("GUIDED")[0] == ACCEPTED and ap.arm()[0] == ACCEPTED and ap.takeoff(alt)[0] == ACCEPTED
    v.advance_to(v.time + t_climb)
    return ap


def texts(ap):
    return [h[2] for h in ap.history if h[1] == "statustext"]


def fly(client, ack_cmd, *params):
    ack = client.command(ack_cmd, *params)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, (ack_cmd, ack)


@pytest.fixture
def gcs_pair():
    """A vehicle with FS_GCS_ENABLE 1, the ground station (sysid 255 = SYSID_MYGCS) and a second GCS (sysid 200)."""
    v = vehicle(tcp=True, params={"FS_GCS_ENABLE": 1, "FS_GCS_TIMEOUT": 5})
    gcs = LockstepClient(v, source_system=255)
    other = mavutil.mavlink_connection(f"tcp:127.0.0.1:{v.addresses['tcp'][1]}", source_system=200,
                                       source_component=190, autoreconnect=False)
    yield v, gcs, other
    other.close()
    gcs.close()
    v.close()


def test_gcs_failsafe_counts_only_sysid_mygcs_and_stays_in_rtl(gcs_pair):
    v, gcs, other = gcs_pair
    ap = v.autopilot
    gcs.run(3.0)
    fly(gcs, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
    fly(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    fly(gcs, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 20)
    gcs.run(8.0)
    gcs.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, 150, 0, -20,
                                               0, 0, 0, 0, 0, 0, 0, 0)
    # the ground station goes silent; another system's heartbeats (also MAV_TYPE_GCS) keep coming
    gcs.heartbeat = False
    t0 = gcs.t
    for _ in range(40):  # 4 s < FS_GCS_TIMEOUT
        if round((gcs.t - t0) * 10) % 10 == 0:
            other.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        gcs.step()
    assert ap.mode == "GUIDED" and not ap.fs_gcs
    while gcs.t < t0 + 6.5:
        if round((gcs.t - t0) * 10) % 10 == 0:
            other.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        gcs.step()
    assert ap.fs_gcs and ap.mode == "RTL"  # sysid 200's heartbeats did not count
    assert any(m.get_type() == "STATUSTEXT" and m.text == "GCS Failsafe" and m.severity == M.MAV_SEVERITY_WARNING
               for m in gcs.log)
    # contact back, then lost again while in RTL: stays in RTL (no escalation to LAND)
    gcs.heartbeat = True
    gcs.run(2.0)
    assert not ap.fs_gcs and "GCS Failsafe Cleared" in texts(ap) and ap.mode == "RTL"
    gcs.heartbeat = False
    gcs.run(7.0)
    assert ap.fs_gcs and ap.mode == "RTL" and texts(ap).count("GCS Failsafe") == 2


def test_gcs_failsafe_while_disarmed_refuses_arming(gcs_pair):
    v, gcs, _ = gcs_pair
    ap = v.autopilot
    gcs.run(3.0)
    gcs.heartbeat = False
    gcs.run(6.0)
    assert ap.fs_gcs and not ap.armed  # evaluated while disarmed, too
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_FAILED
    gcs.run(0.3)
    assert any(m.get_type() == "STATUSTEXT" and m.text == "Arm: GCS failsafe on" and m.severity == 2
               for m in gcs.log)
    gcs.heartbeat = True
    gcs.run(1.5)
    assert not ap.fs_gcs
    assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED


def test_gcs_failsafe_is_off_by_default_as_in_arducopter():
    v = vehicle()
    ap = airborne(v)
    ap.set_gcs_heartbeat()
    v.advance_to(v.time + 30.0)
    assert ap.mode == "GUIDED" and not ap.fs_gcs


def test_gcs_timeout_runs_on_the_link_clock():
    """At speed-up 6 a ground station's 1 Hz (wall) heartbeat is 6 s of sim time apart: no failsafe on wall time."""
    wall = [0.0]
    speedup = 6.0
    v = vehicle(params={"FS_GCS_ENABLE": 1, "FS_GCS_TIMEOUT": 5}, link_clock=lambda: wall[0])
    ap = airborne(v)
    t_end = v.time + 60.0
    next_hb = v.time
    while v.time < t_end:
        if v.time >= next_hb:
            ap.set_gcs_heartbeat()
            next_hb += speedup  # once per wall second
        v.advance_to(v.time + 0.5)
        wall[0] += 0.5 / speedup
    assert not ap.fs_gcs and ap.mode == "GUIDED"
    # on simulation time (the default) the same heartbeats trip the failsafe
    v2 = vehicle(params={"FS_GCS_ENABLE": 1, "FS_GCS_TIMEOUT": 5})
    ap2 = airborne(v2)
    next_hb, t_end = v2.time, v2.time + 20.0
    while v2.time < t_end:
        if v2.time >= next_hb:
            ap2.set_gcs_heartbeat()
            next_hb += speedup
        v2.advance_to(v2.time + 0.5)
    assert "GCS Failsafe" in texts(ap2) and ap2.mode == "RTL"  # trips between two heartbeats 6 s apart


@pytest.mark.parametrize(("low_act", "crt_act", "after_low", "after_crit"),
                         [(0, 1, "GUIDED", "LAND"), (2, 1, "RTL", "LAND"), (0, 0, "GUIDED", "GUIDED")])
def test_battery_low_and_critical_actions(low_act, crt_act, after_low, after_crit):
    # capacity thresholds act at once (the voltage ones after BATT_LOW_TIMER); remaining = capacity - used
    batt = BatteryConfig(capacity_mah=5000)
    params = {"BATT_LOW_MAH": 4900, "BATT_CRT_MAH": 4850, "BATT_FS_LOW_ACT": low_act, "BATT_FS_CRT_ACT": crt_act}
    v = vehicle(battery=batt, params=params)
    ap = airborne(v)
    t0 = v.time
    while not ap.fs_batt_low and v.time < t0 + 60:
        v.advance_to(v.time + 0.2)
    assert ap.fs_batt_low and not ap.fs_batt_crit and ap.mode == after_low
    assert any(t.startswith("Battery 1 is low") for t in texts(ap)) and "Battery Failsafe" in texts(ap)
    while not ap.fs_batt_crit and v.time < t0 + 120:
        v.advance_to(v.time + 0.2)
    assert ap.fs_batt_crit and ap.mode == after_crit
    assert any(t.startswith("Battery 1 is critical") for t in texts(ap))


def _lose_gnss(v):
    """GNSS gone: no more fixes (what SIM_GPS1_ENABLE 0 does to the sensors)."""
    v.sensors.update_gnss = lambda *a, **k: None


def test_gnss_loss_trips_the_ekf_failsafe_and_lands():
    v = vehicle(tcp=True)
    ap = airborne(v)
    c = LockstepClient(v)
    try:
        c.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_EXTENDED_STATUS, 2, 1)
        c.run(2.0)
        _lose_gnss(v)
        c.run(7.0)
        assert ap.mode == "GUIDED" and not ap.failsafe.ekf  # dead reckoning for a while
        c.run(4.0)
        assert ap.failsafe.ekf and ap.mode == "LAND" and not ap.position_ok()
        assert "EKF variance" in texts(ap)
        st = [m for m in c.run(1.0) if m.get_type() == "SYS_STATUS"][-1]
        assert not st.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_GPS
        assert ap.set_mode("GUIDED")[0] == FAILED  # armed: position modes need a position
        assert "Mode change to GUIDED failed: requires position" in texts(ap)
    finally:
        c.close()
        v.close()


def test_ekf_failsafe_althold_action_and_thresh_zero_disables():
    v = vehicle(params={"FS_EKF_ACTION": 2})
    ap = airborne(v)
    _lose_gnss(v)
    v.advance_to(v.time + 12.0)
    assert ap.failsafe.ekf and ap.mode == "ALT_HOLD"
    v = vehicle(params={"FS_EKF_THRESH": 0})
    ap = airborne(v)
    _lose_gnss(v)
    v.advance_to(v.time + 20.0)
    assert not ap.failsafe.ekf and ap.mode == "GUIDED"


def test_fence_breach_rtl_and_sys_status_geofence_bit():
    v = vehicle(tcp=True, params={"FENCE_ENABLE": 1, "FENCE_RADIUS": 40, "FENCE_ALT_MAX": 30})
    c = LockstepClient(v)
    ap = v.autopilot
    try:
        c.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_EXTENDED_STATUS, 2, 1)
        c.run(3.0)
        st = c.wait_type("SYS_STATUS")
        assert st.onboard_control_sensors_present & GEOFENCE and st.onboard_control_sensors_enabled & GEOFENCE
        assert st.onboard_control_sensors_health & GEOFENCE
        fly(c, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
        fly(c, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        fly(c, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 15)
        c.run(8.0)
        # a position target beyond the fence is refused (ArduCopter's check_destination_within_fence)...
        c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, 80, 0, -15,
                                                 0, 0, 0, 0, 0, 0, 0, 0)
        c.step(0.1)
        assert ap.tgt_pos[0] < 1.0
        # ...a velocity is not: fly north at 5 m/s until the fence stops it
        breach = None
        for _ in range(150):
            c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b110111000111, 0, 0, 0,
                                                     5, 0, 0, 0, 0, 0, 0, 0)
            breach = next((m for m in c.step(0.2) if m.get_type() == "STATUSTEXT"
                           and m.text == "Circle fence breached"), None)
            if breach is not None:
                break
        c.inbox.clear()
        assert breach is not None and ap.mode == "RTL"
        assert 38.0 < math.hypot(*ap.pos[:2]) < 45.0  # at the circle, not at the target
        st = c.wait_type("SYS_STATUS")
        assert st.onboard_control_sensors_enabled & GEOFENCE and not st.onboard_control_sensors_health & GEOFENCE
        cleared = c.wait(lambda m: m.get_type() == "STATUSTEXT" and m.text == "Fence breach cleared", 20.0)
        assert cleared is not None
        st = c.wait_type("SYS_STATUS")
        assert st.onboard_control_sensors_health & GEOFENCE
        c.run(40.0)
        assert not ap.armed and math.hypot(*v.truth().position_ned[:2]) < 2.0
    finally:
        c.close()
        v.close()


def test_fence_disabled_by_default_but_present_and_rtl_stays_below_alt_max():
    v = vehicle()
    present, enabled, health = v.autopilot.sensor_health()
    assert present & GEOFENCE and not enabled & GEOFENCE and health & GEOFENCE  # FENCE_TYPE 7, FENCE_ENABLE 0
    v = vehicle(params={"FENCE_ENABLE": 1, "FENCE_ALT_MAX": 25, "RTL_ALT": 4000, "RTL_CONE_SLOPE": 0})
    ap = airborne(v)
    ap.goto(60.0, 0.0, -10.0)
    v.advance_to(v.time + 15.0)
    assert ap.set_mode("RTL")[0] == ACCEPTED
    assert ap.rtl_alt == pytest.approx(23.0)  # FENCE_ALT_MAX - FENCE_MARGIN, not RTL_ALT
    v.advance_to(v.time + 15.0)
    assert -v.truth().position_ned[2] < 24.0 and not ap.failsafe.fence_breaches
    assert ap.set_mode("GUIDED")[0] == ACCEPTED and ap.goto(0.0, 0.0, -30.0)[0] == ACCEPTED
    v.advance_to(v.time + 10.0)
    assert ap.mode == "RTL" and "Max Alt fence breached" in texts(ap)


def test_fence_names_as_arducopter():
    from sitl.failsafe import fence_names
    assert fence_names(2) == "Circle fence" and fence_names(3) == "Max Alt and Circle fences"
    assert fence_names(7) == "Max Alt, Circle and Polygon fences"


def test_rtl_climb_min_and_cone_slope():
    v = vehicle(params={"RTL_CLIMB_MIN": 500})
    ap = airborne(v, alt=20.0, t_climb=12.0)
    ap.goto(100.0, 0.0, -20.0)
    v.advance_to(v.time + 20.0)
    assert ap.set_mode("RTL")[0] == ACCEPTED
    assert ap.rtl_alt == pytest.approx(ap.rel_alt() + 5.0, abs=0.01)  # above RTL_ALT 15 m: climbs 5 m anyway
    v = vehicle()
    ap = airborne(v, alt=5.0, t_climb=8.0)
    ap.goto(2.0, 0.0, -5.0)
    v.advance_to(v.time + 5.0)
    assert ap.set_mode("RTL")[0] == ACCEPTED
    # near home the cone keeps it low: distance × RTL_CONE_SLOPE 3, not below the current altitude (4.6 has no
    # 2.5 m minimum climb; RTL_ALT_MIN is 30 cm)
    cone = math.hypot(ap.pos[0], ap.pos[1]) * 3.0
    assert cone < 15.0 and ap.rtl_alt == pytest.approx(max(cone, ap.rel_alt()), abs=0.01)
    assert ap.rtl_alt < ap.rel_alt() + 2.5


def test_radio_failsafe_rtl_and_arming_refusal():
    """SIM_RC_FAIL 1 (the receiver sends no pulses): radio failsafe → RTL (FS_THR_ENABLE 1); cleared when the
    pulses return; arming refused while it stands."""
    v = vehicle()
    ap = airborne(v)
    assert v.set_param("SIM_RC_FAIL", 1)[0]
    v.advance_to(v.time + 0.5)
    assert ap.failsafe.radio and ap.mode == "RTL" and "Radio Failsafe" in texts(ap)
    assert v.set_param("SIM_RC_FAIL", 0)[0]
    v.advance_to(v.time + 0.5)
    assert not ap.failsafe.radio and "Radio Failsafe Cleared" in texts(ap)
    v = vehicle()
    v.advance_to(3.0)
    v.set_param("SIM_RC_FAIL", 1)
    v.advance_to(3.5)
    assert v.autopilot.arm() == (FAILED, None)
    assert ("statustext", 2, "Arm: Throttle below failsafe") in v.autopilot.events


def test_guided_is_accepted_while_disarmed_without_position():
    v = vehicle(sensors=SensorConfig(fix_time_s=3.0, ekf_ready_s=8.0))
    ap = v.autopilot
    v.advance_to(1.0)
    assert not ap.ekf_ok
    for mode in ("GUIDED", "LOITER", "RTL", "AUTO", "GUIDED"):
        assert ap.set_mode(mode) == (ACCEPTED, None) and ap.mode == mode


def test_sysid_enforce_ignores_other_systems():
    v = vehicle(tcp=True, params={"SYSID_ENFORCE": 1, "SYSID_MYGCS": 250})
    c = LockstepClient(v, source_system=255)
    try:
        c.run(3.0)
        c.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 0, 0, 0,
                                0, 0)
        assert c.wait_type("COMMAND_ACK", 1.0) is None and v.autopilot.mode == "STABILIZE"
    finally:
        c.close()
        v.close()


def test_rc_override_and_manual_control_from_sysid_mygcs_feed_the_gcs_timer():
    """GCS_MAVLINK::handle_rc_channels_override / handle_manual_control call sysid_myggcs_seen as a heartbeat."""
    v = vehicle(tcp=True, params={"FS_GCS_ENABLE": 1, "FS_GCS_TIMEOUT": 5})
    gcs = LockstepClient(v, source_system=255)
    try:
        ap = v.autopilot
        gcs.run(3.0)
        gcs.heartbeat = False
        t0 = gcs.t
        while gcs.t < t0 + 8.0:  # no HEARTBEAT, but RC overrides then MANUAL_CONTROL at 2 Hz
            if round((gcs.t - t0) * 10) % 5 == 0:
                if gcs.t < t0 + 4.0:
                    gcs.mav.rc_channels_override_send(1, 1, *([65535] * 8))
                else:
                    gcs.mav.manual_control_send(1, 0, 0, 500, 0, 0)
            gcs.step()
        assert not ap.fs_gcs
        gcs.run(6.0)
        assert ap.fs_gcs
    finally:
        gcs.close()
        v.close()


def test_arming_checks_zero_keeps_only_the_mandatory_checks():
    """ARMING_CHECK 0: the GCS failsafe no longer refuses arming, the position a mode needs still does."""
    v = vehicle(sensors=SensorConfig(fix_time_s=3.0, ekf_ready_s=8.0), params={"ARMING_CHECK": 0})
    ap = v.autopilot
    v.advance_to(1.0)
    assert ap.set_mode("GUIDED")[0] == ACCEPTED and ap.arm()[0] == FAILED
    assert ("statustext", 2, "Arm: Need Position Estimate") in ap.events
    assert not any(e[-1] == "Arm: GPS 1: Bad fix" for e in ap.events if e[0] == "statustext")
    assert ap.set_mode("STABILIZE")[0] == ACCEPTED
    ap.failsafe.gcs = True
    assert ap.arm()[0] == ACCEPTED and ("statustext", 4, "Warning: Arming Checks Disabled") in ap.events


def test_auto_is_not_armable_and_mode_check_follows_the_prearm_checks():
    """AUTO allows arming only with AUTO_OPTIONS bit 0 (default 0); arm_checks runs after the pre-arm checks."""
    v = vehicle(sensors=SensorConfig(fix_time_s=3.0, ekf_ready_s=8.0))
    ap = v.autopilot
    v.advance_to(1.0)
    assert ap.set_mode("AUTO")[0] == ACCEPTED and ap.arm()[0] == FAILED
    arm_texts = [e[2] for e in ap.events if e[0] == "statustext" and e[2].startswith("Arm:")]
    assert arm_texts and "Arm: AUTO mode not armable" not in arm_texts  # the pre-arm failure first
    v.advance_to(9.0)
    assert ap.arm()[0] == FAILED and ("statustext", 2, "Arm: AUTO mode not armable") in ap.events


def test_geofence_health_bit_is_set_without_a_fence():
    """GCS::update_sensor_status_flags: GEOFENCE healthy unless AC_Fence::sys_status_failed (present and breached)."""
    v = vehicle(params={"FENCE_TYPE": 4})  # polygon only, no points: not present
    present, enabled, health = v.autopilot.sensor_health()
    assert not present & GEOFENCE and not enabled & GEOFENCE and health & GEOFENCE
