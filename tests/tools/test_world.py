"""tools.world: seeded streams, the lockstep clock over the real SITL, poses, the RF scene, the MAVLink relay."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pymap3d
import pytest

from tools import scenario as sc
from tools import world


@pytest.fixture(scope="module")
def smoke():
    return sc.load("ci_smoke")


def test_streams_are_seeded_and_independent(smoke):
    a = {k: g.random(3) for k, g in world.streams(smoke).items()}
    b = {k: g.random(3) for k, g in world.streams(smoke).items()}
    c = {k: g.random(3) for k, g in world.streams(smoke.with_seed(smoke.seed + 1)).items()}
    assert list(a) == list(world.STREAMS)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert not any(np.array_equal(a[k], c[k]) for k in a)
    assert len({tuple(v) for v in a.values()}) == len(a)  # no two components share a stream


def test_geodesy_round_trip_and_wind(smoke):
    lat, lon, alt = world.enu_to_geodetic(smoke, 30.0, -20.0, 5.0)
    e, n, u = world.geodetic_to_enu(smoke, lat, lon, alt)
    assert (e, n, u) == pytest.approx((30.0, -20.0, 5.0), abs=1e-6)
    # wind from the west (270°) blows toward the east
    s = dataclasses.replace(smoke, wind=sc.Wind(speed_ms=4.0, direction_deg=270.0))
    vn, ve = world.wind_ned(s)
    assert vn == pytest.approx(0.0, abs=1e-9) and ve == pytest.approx(4.0)


def test_interpolate_short_way_round():
    def sample(t, e, yaw):
        return world.TruthSample(t, (e, 0.0, 10.0), (1.0, 0.0, 0.0), 0.0, 0.0, yaw, 0, 0, 0, 16.0, 1.0, False)

    hist = [sample(0.0, 0.0, math.radians(179.0)), sample(1.0, 2.0, math.radians(-179.0))]
    pos, vel, (_, _, yaw) = world.interpolate(hist, [0.0, 1.0], 0.25)
    assert pos[0] == pytest.approx(0.5)
    assert abs(math.degrees(yaw)) == pytest.approx(179.5)  # through ±180°, not through 0°
    assert world.interpolate(hist, [0.0, 1.0], 5.0)[0][0] == 2.0  # held beyond the history


def test_lockstep_timeline_drives_the_real_vehicle(smoke):
    streams = world.streams(smoke)
    vehicle = world.build_vehicle(smoke, streams["vehicle"], tcp_port=0)
    caps = []
    try:
        tl = world.LockstepTimeline(smoke, vehicle, streams["faults"], on_capture=caps.append)
        t0 = tl.next_capture(0.01)
        t1 = tl.next_capture(0.01)
        assert (t0, t1) == (0.0, pytest.approx(1.0))
        assert vehicle.time == pytest.approx(1.01, abs=vehicle.autopilot.dt)  # the world stands at the capture end
        assert [c.index for c in caps] == [0, 1]
        # the pose is the vehicle's truth in the scenario's ENU frame: it stands at home on its legs
        pose = tl.pose(1.005)
        truth = vehicle.truth()
        e, n, u = pymap3d.geodetic2enu(truth.lat, truth.lon, truth.alt_amsl, smoke.origin.lat_deg,
                                       smoke.origin.lon_deg, smoke.origin.alt_m)
        assert pose.position_enu == pytest.approx([e, n, u], abs=1e-3)
        assert pose.position_enu[:2] == pytest.approx(smoke.uav.home[:2], abs=0.05)
        assert 0.0 < pose.position_enu[2] < 0.5
        assert pose.yaw == pytest.approx(truth.yaw, abs=1e-6)
        # truth recorded at 10 Hz of sim time plus the edges of each capture
        expected = [0.0, 0.01] + [0.1 * k for k in range(1, 11)] + [1.01]
        assert tl.times == pytest.approx(expected, abs=vehicle.autopilot.dt)
    finally:
        vehicle.close()


def test_continuous_capture_loss_and_time_limit(smoke):
    s = dataclasses.replace(smoke, radio=dataclasses.replace(smoke.radio, capture_interval_s=0.0),
                            time_limit_s=0.5)
    streams = world.streams(s)
    vehicle = world.build_vehicle(s, streams["vehicle"], tcp_port=0)
    try:
        tl = world.LockstepTimeline(s, vehicle, streams["faults"])
        starts = [tl.next_capture(0.1) for _ in range(3)]
        assert starts == pytest.approx([0.0, 0.1, 0.2])  # back to back
        with pytest.raises(world.SimulationOver, match="time_limit_s"):
            for _ in range(10):
                tl.next_capture(0.1)
        assert tl.over is not None
        assert not isinstance(world.SimulationOver("x"), Exception)  # onboard's `except Exception` lets it pass
    finally:
        vehicle.close()
    lossy = dataclasses.replace(smoke, faults=sc.Faults(sdr_buffer_loss=0.5))
    streams = world.streams(lossy)
    vehicle = world.build_vehicle(lossy, streams["vehicle"], tcp_port=0)
    try:
        tl = world.LockstepTimeline(lossy, vehicle, streams["faults"])
        starts = [tl.next_capture(0.01) for _ in range(12)]
        gaps = np.diff(starts)
        assert np.all(np.abs(gaps - np.round(gaps)) < 1e-9) and gaps.max() >= 2.0  # whole intervals skipped
        assert sum(c.lost_before for c in tl.captures) == round(starts[-1] - 11)
    finally:
        vehicle.close()


def test_rf_scene_from_scenario(smoke):
    scene = world.build_rf_scene(smoke, world.streams(smoke)["scene"])
    assert [u.ue_id for u in scene.ues] == [u.id for u in smoke.ues]
    assert scene.carrier_hz == smoke.gnb.carrier_hz
    assert np.allclose(scene.ues[0].position(0.0), smoke.ues[0].position)
    from rf_emulator.pose import UavPose

    near = scene.link_report(0.0, UavPose(position_enu=np.array([*smoke.ues[0].position[:2], 25.0])))
    far = scene.link_report(0.0, UavPose(position_enu=np.array([200.0, 200.0, 25.0])))
    pl = {(d["ue_id"], d["antenna"]): d["pathloss_db"] for d in near}
    pl_far = {(d["ue_id"], d["antenna"]): d["pathloss_db"] for d in far}
    assert pl[("UE1", 0)] < pl_far[("UE1", 0)] - 10  # path loss follows the geometry of the scenario
    # the same seed gives the same scene draws, another seed others
    again = world.build_rf_scene(smoke, world.streams(smoke)["scene"])
    other = world.build_rf_scene(smoke, world.streams(smoke.with_seed(7))["scene"])
    assert [u.cfo_hz for u in again.ues] == [u.cfo_hz for u in scene.ues]
    assert [u.cfo_hz for u in other.ues] != [u.cfo_hz for u in scene.ues]


def test_mavlink_outages_take_the_onboard_link_down(smoke):
    """faults.mavlink_outages: the vehicle's onboard link (role "onboard") drops every byte both ways over the
    window, by sim time, while a ground-station link on the same vehicle carries on."""
    from pymavlink import mavutil

    s = dataclasses.replace(smoke, faults=sc.Faults(mavlink_outages=((2.0, 2.0),)))
    w = world.World(s, None, gcs=["tcpin:127.0.0.1:0"])
    (gcs_url, (host, gcs_port)), = w.gcs_addresses
    assert gcs_url == f"tcpin:127.0.0.1:{gcs_port}"
    conn = mavutil.mavlink_connection(w.mavlink_url, source_system=1, source_component=191, autoreconnect=False)
    gcs = mavutil.mavlink_connection(f"tcp:{host}:{gcs_port}", source_system=255, source_component=190,
                                     autoreconnect=False)
    try:
        heard, gcs_heard = {}, {}
        for k in range(6):
            conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                                    0, 0, 0)
            w.timeline.next_capture(0.01)
            for c, d in ((conn, heard), (gcs, gcs_heard)):
                msgs = []
                while (m := c.recv_msg()) is not None:
                    msgs.append(m)
                d[k] = [(m.get_srcComponent(), m.get_type()) for m in msgs if m.get_type() == "HEARTBEAT"]
        assert heard[0] + heard[1] and heard[5]
        # 2.0 < t < 4.0: nothing gets through (the vehicle heartbeat stamped 2.0 goes out in the step that ends at
        # the outage start, before the fault is applied; heard[2] holds at most that one)
        assert len(heard[2]) <= 1 and heard[3] == []
        assert all((1, "HEARTBEAT") in gcs_heard[k] for k in range(1, 6))  # the ground station still hears it
        # the onboard computer's heartbeats reach the ground station, but not while its link is down
        via = [k for k in range(6) if (191, "HEARTBEAT") in gcs_heard[k]]
        assert 1 in via and 5 in via and 3 not in via
        ep = w.vehicle.endpoint
        assert ep.dropped["onboard"]["out"] > 0 and ep.dropped["onboard"]["in"] > 0 and ep.dropped["gcs"]["out"] == 0
        assert [(t, r, d) for t, r, d in ep.link_events] == [(pytest.approx(2.0, abs=0.03), "onboard", True),
                                                              (pytest.approx(4.0, abs=0.03), "onboard", False)]
    finally:
        conn.close()
        gcs.close()
        w.close()


def test_warm_up_of_the_pluto_changes_no_byte(smoke):
    """VirtualPluto.warm_up (run before a real-time clock starts) loads the kernels on a copy of the scene: the
    captures after it are the bytes of a Pluto that was never warmed."""
    raws = []
    for warm in (False, True):
        streams = world.streams(smoke)
        scene = world.build_rf_scene(smoke, streams["scene"])
        vehicle = world.build_vehicle(smoke, streams["vehicle"], tcp_port=0)
        try:
            tl = world.LockstepTimeline(smoke, vehicle, streams["faults"])
            pluto = world.build_pluto(smoke, scene, tl, streams["pluto"])
            if warm:
                pluto.warm_up()
            raws.append([pluto.capture()[0].tobytes() for _ in range(2)])
        finally:
            vehicle.close()
    assert raws[0] == raws[1]
    assert any(np.frombuffer(r, np.int16).any() for r in raws[0])  # real samples, not an empty buffer
