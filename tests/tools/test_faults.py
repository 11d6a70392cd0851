"""The fault catalogue and the scenario's fault timeline: errors naming file, key and reason; the scheduler
applying each fault at its exact sim time in the lockstep clock (SIM_* parameters on a vehicle, restored after),
live injection's checks, and a ground station's SIM_* PARAM_SET on the event stream.

The SIM_* parameters' effects on the flight belong to sitl (docs/faults.md); here a small vehicle double records
the parameters it is given, which is all the fault mechanism promises."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import pytest

from tools import faults as fl
from tools import scenario as sc
from tools import world
from tools.events import EventBus
from tools.fault_scheduler import FaultScheduler, WorldSinks, watch_sim_params


def _write(tmp_path, body: str, name="f.toml"):
    p = tmp_path / name
    p.write_text('extends = "ci_smoke"\n' + body)
    return p


@pytest.mark.parametrize("body, key, why", [
    ('[[faults.event]]\nfault = "gnss_lost"\nstart_s = 10\n', "faults.event[0].fault", "unknown fault 'gnss_lost'"),
    ('[[faults.event]]\nfault = "wind"\nstart_s = 10\n', "faults.event[0].speed_ms", "wind needs speed_ms"),
    ('[[faults.event]]\nfault = "wind"\nstart_s = 10\nspeed_ms = 50\n', "faults.event[0].speed_ms",
     "must be ≤ 30 m/s, got 50"),
    ('[[faults.event]]\nfault = "motor"\nstart_s = 10\nmotor = 1.5\n', "faults.event[0].motor", "integer"),
    ('[[faults.event]]\nfault = "gnss_loss"\nstart_s = 10\nnorth_m = 3\n', "faults.event[0].north_m",
     "no parameter 'north_m'"),
    ('[[faults.event]]\nfault = "gnss_loss"\nstart_s = -1\n', "faults.event[0].start_s", "≥ 0"),
    ('[[faults.event]]\nfault = "gnss_loss"\nstart_s = 5\nduration_s = 0\n', "faults.event[0].duration_s", "> 0"),
    ('[[faults.event]]\nfault = "gnss_loss"\n', "faults.event[0].start_s", "is required"),
    ('[[faults.event]]\nfault = "ue_silent"\nstart_s = 5\nue = "UE9"\n', "faults.event[0].ue", "no UE 'UE9'"),
    ('[[faults.event]]\nfault = "sdr_overflow"\nstart_s = 5\nduration_s = 3\n', "faults.event[0].duration_s",
     "instantaneous"),
    ('[[faults.event]]\nfault = "battery"\nstart_s = 5\n', "faults.event[0].voltage_v", "at least one of"),
    ('[[faults.event]]\nfault = "gnss_loss"\nstart_s = 10\nduration_s = 30\n'
     '[[faults.event]]\nfault = "gnss_loss"\nstart_s = 20\n', "faults.event[1]", "overlaps faults.event[0]"),
    ('[[faults.event]]\nfault = "ue_silent"\nstart_s = 10\nue = "UE1"\n'
     '[[faults.event]]\nfault = "gnss_loss"\nstart_s = 20\n', None, None),
    ('[faults]\nmavlink_outages = [[10.0, 5.0]]\n[[faults.event]]\nfault = "onboard_link_down"\nstart_s = 12\n',
     "faults.event[0]", "overlaps faults.mavlink_outages[0]"),
])
def test_scenario_fault_errors_name_file_key_and_reason(tmp_path, body, key, why):
    p = _write(tmp_path, body)
    if key is None:
        s = sc.load(p)
        assert [e.fault for e in s.faults.events] == ["ue_silent", "gnss_loss"]
        return
    with pytest.raises(sc.ScenarioError) as e:
        sc.load(p)
    assert e.value.source == str(p) and e.value.key == key, str(e.value)
    assert why in e.value.reason, str(e.value)


def test_timeline_parsed_with_types_defaults_and_outages_as_link_events(tmp_path):
    p = _write(tmp_path, '[faults]\nsdr_buffer_loss = 0.1\nmavlink_outages = [[50.0, 5.0]]\n'
                         '[[faults.event]]\nfault = "motor"\nstart_s = 120\nduration_s = 2\nmotor = 3\n'
                         '[[faults.event]]\nfault = "gnss_glitch"\nstart_s = 20\nnorth_m = 15\n')
    f = sc.load(p).faults
    assert f.sdr_buffer_loss == 0.1 and f.mavlink_outages == ((50.0, 5.0),)
    assert [(e.fault, e.start_s, e.duration_s) for e in f.events] == [
        ("gnss_glitch", 20.0, None), ("onboard_link_down", 50.0, 5.0), ("motor", 120.0, 2.0)]
    assert f.events[2].params == {"motor": 3, "thrust": 0.0} and f.events[0].params == {"north_m": 15.0,
                                                                                       "east_m": 0.0}
    assert f.events[1].note == "mavlink_outages[0]"
    # programmatic Faults keep working as before, outages among the events
    assert [e.fault for e in sc.Faults(mavlink_outages=((1.0, 2.0),)).events] == ["onboard_link_down"]


def test_catalogue_sim_parameters_and_units():
    motor = fl.request("motor", {"motor": 2, "thrust": 0.3})
    assert motor.spec.sim_params(motor.params, {}) == {"SIM_ENGINE_FAIL": 2.0, "SIM_ENGINE_MUL": 0.3}
    g = fl.request("gnss_glitch", {"north_m": 111.32, "east_m": 0.0})
    vals = g.spec.sim_params(g.params, {"lat_deg": 45.0})
    assert vals["SIM_GPS1_GLTCH_X"] == pytest.approx(1e-3) and vals["SIM_GPS1_GLTCH_Y"] == 0.0
    g = fl.request("gnss_glitch", {"east_m": "78.71"})  # strings from the command line are converted
    assert g.spec.sim_params(g.params, {"lat_deg": 45.0})["SIM_GPS1_GLTCH_Y"] == pytest.approx(1e-3, rel=1e-3)
    b = fl.request("battery", {"voltage_v": 13.2})
    assert b.params == {"voltage_v": 13.2} and b.spec.sim_params(b.params, {}) == {"SIM_BATT_VOLTAGE": 13.2}
    assert fl.fault_of_param("SIM_WIND_SPD") == "wind" and fl.fault_of_param("WPNAV_SPEED") is None
    names = [row["fault"] for row in fl.describe()]
    assert {"gnss_loss", "ue_silent", "usb_disconnect", "gcs_link_down"} <= set(names)
    with pytest.raises(fl.FaultError, match="rc_fail.*mode|mode: must be one of 1, 2"):
        fl.request("rc_fail", {"mode": 3})


class FakeVehicle:
    """advance_to/truth as the lockstep clock needs; set_param/get_param recorded at the vehicle's time."""

    def __init__(self, params=None):
        self.time = 0.0
        self.values = {"SIM_GPS1_ENABLE": 1.0, "SIM_ENGINE_FAIL": 0.0, "SIM_ENGINE_MUL": 1.0,
                       "SIM_WIND_SPD": 2.0, "SIM_WIND_DIR": 90.0, "SIM_WIND_TURB": 0.0, **(params or {})}
        self.log = []
        self.steps = []
        self.params = SimpleNamespace(listeners=[], values=self.values)
        self.endpoint = SimpleNamespace(set_link_down=lambda role, down: self.log.append((self.time, role, down)))

    def set_param(self, name, value):
        self.values[name] = float(value)
        self.log.append((self.time, name, float(value)))
        for fn in self.params.listeners:
            fn(name, float(value))
        return True, ""

    def get_param(self, name):
        return self.values[name]

    def advance_to(self, t):
        self.steps.append(t)
        self.time = t

    def truth(self):
        return SimpleNamespace(t=self.time, lat=45.0, lon=9.0, alt_amsl=100.0, velocity_ned=(0.0, 0.0, 0.0),
                               roll=0.0, pitch=0.0, yaw=0.0, battery_voltage=16.0, battery_remaining=1.0,
                               on_ground=True)


def _world(scenario, vehicle):
    bus = EventBus()
    got = []
    bus.subscribe(got.append, inline=True)
    w = SimpleNamespace(scenario=scenario, vehicle=vehicle, scene=None, pluto=None, relay=None)
    sinks = WorldSinks(w)
    clock = {}
    sched = FaultScheduler(bus, sinks, lambda: clock["tl"].t, tuple(u.id for u in scenario.ues))
    for req in scenario.faults.events:
        sched.schedule(req)
    tl = world.LockstepTimeline(scenario, vehicle, faults=sched)
    clock["tl"] = tl
    return tl, sched, got, bus, sinks


def test_lockstep_applies_sim_faults_at_exact_times_and_restores(tmp_path):
    p = _write(tmp_path, '[[faults.event]]\nfault = "gnss_loss"\nstart_s = 1.234\nduration_s = 0.5\n'
                         '[[faults.event]]\nfault = "motor"\nstart_s = 2.0\nduration_s = 1.05\nmotor = 4\n'
                         'thrust = 0.2\n[[faults.event]]\nfault = "gcs_link_down"\nstart_s = 2.5\nduration_s = 1\n')
    s = sc.load(p)
    v = FakeVehicle()
    tl, sched, got, _, _ = _world(s, v)
    tl.advance_to(5.0)
    assert (1.234, "SIM_GPS1_ENABLE", 0.0) in v.log and (1.734, "SIM_GPS1_ENABLE", 1.0) in v.log
    assert (2.0, "SIM_ENGINE_FAIL", 8.0) in v.log and (2.0, "SIM_ENGINE_MUL", 0.2) in v.log
    assert (3.05, "SIM_ENGINE_FAIL", 0.0) in v.log and (3.05, "SIM_ENGINE_MUL", 1.0) in v.log
    assert (2.5, "gcs", True) in v.log and (3.5, "gcs", False) in v.log
    assert 1.234 in v.steps and 1.734 in v.steps  # the clock stopped the step exactly there
    kinds = [(e.t_sim, e.kind, e.name) for e in got]
    assert kinds == [(1.234, "fault_start", "gnss_loss"), (1.734, "fault_end", "gnss_loss"),
                     (2.0, "fault_start", "motor"), (2.5, "fault_start", "gcs_link_down"),
                     (3.05, "fault_end", "motor"), (3.5, "fault_end", "gcs_link_down")]
    assert got[0].detail["applied"] is True and got[0].detail["sim_params"] == {"SIM_GPS1_ENABLE": 0.0}
    assert math.isinf(sched.next_time())
    # the truth history keeps its 10 Hz grid: fault boundaries add no truth sample
    assert all(abs(t * 10 - round(t * 10)) < 1e-6 for t in tl.times)


def test_unsupported_scenario_fault_is_published_not_fatal(tmp_path):
    s = sc.load(_write(tmp_path, '[[faults.event]]\nfault = "rc_fail"\nstart_s = 0.5\nduration_s = 1\n'))

    class OldVehicle(FakeVehicle):  # the built-in sitl before the SIM_* effects: no set_param, no SIM_RC_FAIL
        set_param = None

    v = OldVehicle()
    tl, _, got, _, _ = _world(s, v)
    tl.advance_to(3.0)
    assert [(e.kind, e.detail["applied"]) for e in got] == [("fault_start", False)]
    assert "SIM_RC_FAIL" in got[0].detail["error"]


def test_live_injection_checks_and_conflicts(tmp_path):
    s = sc.load(_write(tmp_path, '[[faults.event]]\nfault = "wind"\nstart_s = 10\nduration_s = 5\nspeed_ms = 8\n'))
    v = FakeVehicle()
    tl, sched, got, _, _ = _world(s, v)
    tl.advance_to(2.0)
    req = sched.inject("gnss_loss", {}, 3.0)
    assert req.start_s == 2.0 and req.source == "inject"
    with pytest.raises(fl.FaultError, match="conflicts with gnss_loss"):
        sched.inject("gnss_loss", {}, 1.0)
    with pytest.raises(fl.FaultError, match="conflicts with wind"):  # the scheduled gust shares SIM_WIND_*
        sched.inject("wind", {"speed_ms": 3}, 20.0)
    with pytest.raises(fl.FaultError, match="unknown fault"):
        sched.inject("meteor", {})
    with pytest.raises(fl.FaultError, match="ue"):
        sched.inject("ue_silent", {"ue": "nobody"})
    with pytest.raises(fl.FaultError, match="RF scene"):  # this world has no scene: refused up front
        sched.inject("ue_silent", {"ue": "UE1"})
    tl.advance_to(6.0)
    assert [(e.t_sim, e.kind, e.name, e.source) for e in got] == [
        (2.0, "fault_start", "gnss_loss", "inject"), (5.0, "fault_end", "gnss_loss", "inject")]
    assert sched.status()["scheduled"][0]["fault"] == "wind"


def test_gcs_sim_param_set_is_a_param_event_but_the_faults_own_are_not(tmp_path):
    s = sc.load(_write(tmp_path, '[[faults.event]]\nfault = "gnss_loss"\nstart_s = 1\nduration_s = 1\n'))
    v = FakeVehicle()
    tl, _, got, bus, sinks = _world(s, v)
    assert watch_sim_params(bus, v, sinks)
    tl.advance_to(0.5)
    v.set_param("SIM_WIND_SPD", 7.0)  # as a ground station's PARAM_SET reaches the vehicle's Params
    v.set_param("WPNAV_SPEED", 300.0)  # not a SIM_* name: not on the stream
    tl.advance_to(3.0)
    assert [(e.kind, e.name, e.source) for e in got] == [("param", "SIM_WIND_SPD", "gcs"),
                                                         ("fault_start", "gnss_loss", "scenario"),
                                                         ("fault_end", "gnss_loss", "scenario")]
    assert got[0].t_sim == 0.5 and got[0].detail == {"value": 7.0, "fault": "wind"}


def test_outages_of_the_scenario_without_a_router_are_published_not_applied(tmp_path):
    """A vehicle without the MAVLink router (a real arducopter's relay only observes): the scenario's outage is
    published with ``applied: false`` and the reason, the run goes on; a live one is refused naming the router."""
    s = dataclasses.replace(sc.load("ci_smoke"), faults=sc.Faults(mavlink_outages=((1.0, 1.0),)))

    class NoRouter(FakeVehicle):
        pass

    v = NoRouter()
    del v.endpoint
    bus = EventBus()
    got = []
    bus.subscribe(got.append, inline=True)
    w = SimpleNamespace(scenario=s, vehicle=v, scene=None, pluto=None)
    sched = FaultScheduler(bus, WorldSinks(w), lambda: 0.0)
    for req in s.faults.events:
        sched.schedule(req)
    sched.due(1.0)
    sched.due(2.0)
    assert [(e.kind, e.name, e.detail.get("applied")) for e in got] == [("fault_start", "onboard_link_down", False)]
    assert "router" in got[0].detail["error"]
    with pytest.raises(fl.FaultError, match="router"):  # a live one needs the router
        sched.inject("onboard_link_down", {}, 1.0)


@pytest.mark.slow
def test_ci_smoke_lockstep_with_rf_faults(tmp_path):
    """ci_smoke with a silent UE, an overflow burst and a USB disconnect: each in its exact window, in the link
    reports, captures and the onboard stack's measurements; the events in summary.json and world.mcap."""
    from tools import runner, worldlog

    p = _write(tmp_path, '[[faults.event]]\nfault = "ue_silent"\nstart_s = 60\nduration_s = 40\nue = "UE2"\n'
                         '[[faults.event]]\nfault = "sdr_overflow"\nstart_s = 30\nbuffers = 3\n'
                         '[[faults.event]]\nfault = "usb_disconnect"\nstart_s = 45.5\nduration_s = 3\n')
    out = tmp_path / "run"
    res = runner.run(sc.load(p), out, progress=False)
    s = res.summary
    # the timeline also holds the mission's phases; the faults are its fault_start/fault_end entries
    tl = [(e["t"], e["kind"], e["name"]) for e in s["timeline"] if e["kind"].startswith("fault_")]
    assert tl == [(30.0, "fault_start", "sdr_overflow"), (45.5, "fault_start", "usb_disconnect"),
                  (48.5, "fault_end", "usb_disconnect"), (60.0, "fault_start", "ue_silent"),
                  (100.0, "fault_end", "ue_silent")]
    assert all(e["detail"].get("applied", True) for e in s["timeline"] if e["kind"].startswith("fault_"))
    logged = [(m["t"], m["kind"], m["name"]) for _, _, m in worldlog.iter_topic(out / "world.mcap", "/events")
              if m["kind"].startswith("fault_")]
    assert logged == tl
    # UE2's link: silent in exactly the captures in [60, 100)
    for _, _, m in worldlog.iter_topic(out / "world.mcap", "/links"):
        ue2 = [lk for lk in m["links"] if lk["ue_id"] == "UE2"]
        silent = 60.0 <= m["t"] < 100.0
        assert all((lk.get("transmitting") is False and lk["rx_power_dbm"] is None) == silent for lk in ue2), m["t"]
    # its measurements: none above the noise while silent (onboard stamps a buffer ~0.1 s before the capture)
    rows, _ = runner._flight_rows(out / "flight.mcap")
    strong = [r["t"] for r in rows if r["ue_id"] == "UE2" and r["snr_db"] > 10]
    assert not [t for t in strong if 59.85 <= t < 99.85]
    assert [t for t in strong if 40 < t < 59.85] and [t for t in strong if 99.85 <= t < 120]
    assert [t for t in rows if t["ue_id"] == "UE1" and 61 < t["t"] < 99 and t["snr_db"] > 10]  # UE1 unaffected
    # the burst: the capture after 30 s skipped three; the disconnect: rx() raised for the captures at 46-48 s
    caps = [m for _, _, m in worldlog.iter_topic(out / "world.mcap", "/captures")]
    lost = [(c["t_start"], c["lost_before"]) for c in caps if c["lost_before"]]
    assert lost == [(34.0, 3)]
    assert s["buffers_lost"] == 3


def test_real_world_scenario_fault_and_gcs_param_set(tmp_path):
    """The built-in vehicle: a scenario gnss_loss sets and restores SIM_GPS1_ENABLE; a PARAM_SET of SIM_WIND_SPD
    from a pymavlink ground station on the vehicle's port becomes a `param` event from the gcs."""
    from pymavlink import mavutil

    s = sc.load(_write(tmp_path, '[[faults.event]]\nfault = "gnss_loss"\nstart_s = 1.0\nduration_s = 1.0\n'))
    w = world.build_world(s)
    try:
        got = []
        w.events.subscribe(got.append, inline=True, replay=True)
        gcs = mavutil.mavlink_connection(w.mavlink_url, source_system=255, source_component=190)
        w.timeline.advance_to(1.5)
        assert w.vehicle.params["SIM_GPS1_ENABLE"] == 0.0
        gcs.mav.param_set_send(1, 1, b"SIM_WIND_SPD", 6.0, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        w.timeline.advance_to(3.0)
        assert w.vehicle.params["SIM_GPS1_ENABLE"] == 1.0 and w.vehicle.params["SIM_WIND_SPD"] == 6.0
        kinds = [(e.kind, e.name, e.source) for e in got]
        assert kinds == [("fault_start", "gnss_loss", "scenario"), ("param", "SIM_WIND_SPD", "gcs"),
                         ("fault_end", "gnss_loss", "scenario")], kinds
        assert got[0].t_sim == 1.0 and got[2].t_sim == 2.0 and 1.5 <= got[1].t_sim <= 3.0
        gcs.close()
    finally:
        w.close()
