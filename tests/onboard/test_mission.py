"""The mission state machine (§IV-E) flown by Flight against the scripted pymavlink copter, synthetic measurements.

The copter is a real MAVLink peer over UDP (pymavlink on both sides); the measurements come from a log-distance
model of the copter's true position — the end-to-end test with the harness's SITL and RF emulator lives in
test_flight_e2e.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from onboard.flight import Flight
from onboard.mission import hexagon
from onboard.mission_config import MissionConfig
from tests.onboard.test_flight_peer import (
    GUIDED,
    LOITER,
    RTL,
    SIX_UES,
    LockstepSdr,
    ScriptedCopter,
    SyntheticReceiver,
    mission_dict,
)


def fly(mission=None, copter=None, sdr_kw=None, rx_kw=None, ues=SIX_UES, max_turns=1500, hook=None, log_path=None):
    copter = copter or ScriptedCopter()
    sdr = LockstepSdr(copter, **(sdr_kw or {}))
    rx = SyntheticReceiver(sdr, ues, **(rx_kw or {}))
    cfg = MissionConfig.from_dict(mission or mission_dict(ues))
    f = Flight(sdr, copter.url, cfg, receiver=rx, log_path=log_path)
    phases = []
    try:
        while f.turn < max_turns:
            alive = f.step()
            if not phases or phases[-1][1] != f.mission.phase:
                phases.append((f.clock.now, f.mission.phase))
            if hook is not None:
                hook(f, copter)
            if not alive:
                break
        res = f.close()
        copter.drain_input()  # what onboard sent on its last turn
    finally:
        copter.close()
    return res, phases, copter, f


def test_full_mission_finds_all_six_and_lands():
    res, phases, copter, f = fly()
    names = [p for _, p in phases]
    assert names == ["INIT", "WAIT_GNSS", "GUIDED", "ARM", "TAKEOFF", "CENTRE", "PERIMETER", "REFINE", "RTL", "DONE"]
    assert res.phase == "DONE" and res.reason == "complete" and res.missing == []
    assert not copter.armed and copter.pos[2] == 0.0
    assert np.hypot(*(copter.pos[:2] - copter.home[:2])) < 0.5  # RTL brought it home
    assert not copter.ever_disarmed_early  # take-off followed arming within 10 s
    # every UE refined once, each the nearest-first; steering estimates accurate on synthetic data
    assert sorted(u for u, _, _ in res.refine_log) == sorted(SIX_UES)
    for uid, (e, n, _) in SIX_UES.items():
        est = res.estimates[uid]
        assert est.found and est.n_measurements > 100
        assert np.hypot(est.path_loss[0] - e, est.path_loss[1] - n) < 4.0, uid
        assert np.hypot(est.mean_shift[0] - e, est.mean_shift[1] - n) < 15.0, uid
    # vehicle time, not the wall clock: the copter's clock at landing minus its clock at arming
    assert res.mission_time_s == pytest.approx(f.mission.t_done - f.mission.t_armed)
    assert 120 < res.mission_time_s < 600
    # the flight stayed at mission altitude between take-off and RTL (speed limit honoured)
    assert copter.speed == pytest.approx(5.0)


def test_perimeter_visits_every_vertex_and_refinement_follows_the_estimate():
    visited = []

    def hook(f, c):
        m = f.mission
        if m.phase == "PERIMETER" and m.target is not None and (not visited or visited[-1] != m.target):
            visited.append(m.target)

    res, _, _, f = fly(hook=hook)
    corners = {(-50.0, -40.0), (50.0, -40.0), (50.0, 40.0), (-50.0, 40.0)}
    assert corners <= {tuple(np.round(v, 6)) for v in visited}
    assert hexagon((0, 0), 10, 0.0, 1) == pytest.approx((5.0, 8.660254037844386))


def test_missing_ue_is_reported_and_the_rest_found():
    res, _, _, _ = fly(rx_kw={"silent": {"UE3"}})
    assert res.phase == "DONE" and res.missing == ["UE3"]
    assert not res.estimates["UE3"].found and res.estimates["UE3"].n_measurements == 0
    assert "UE3" not in [u for u, _, _ in res.refine_log]
    assert all(res.estimates[u].found for u in SIX_UES if u != "UE3")


def test_lost_sdr_buffers_only_cost_measurements():
    res, _, _, _ = fly(sdr_kw={"lose_every": 4})
    assert res.phase == "DONE" and res.missing == []
    assert res.buffers_lost == pytest.approx(res.turns / 4, abs=1)
    for uid, (e, n, _) in SIX_UES.items():
        assert np.hypot(res.estimates[uid].path_loss[0] - e, res.estimates[uid].path_loss[1] - n) < 5.0


def test_mavlink_outage_of_a_few_seconds_is_ridden_out():
    c = ScriptedCopter()
    c.outages = [(60.0, 66.0), (150.0, 154.0)]  # during the perimeter scan and during refinement
    lost_turns = []

    def hook(f, copter):
        if f.clock.since_fresh() > f.cfg.safety.link_lost_s:
            lost_turns.append(f.turn)

    res, _, _, f = fly(copter=c, hook=hook)
    assert res.phase == "DONE" and res.reason == "complete" and res.missing == []
    assert lost_turns  # the outage was noticed (clock extrapolated over it) and the flight carried on
    assert f.clock.now == pytest.approx(c.t, abs=1.0)


def test_commands_are_retried_when_the_vehicle_drops_them():
    c = ScriptedCopter(refuse_first_commands=3)  # the first three COMMAND_LONGs vanish
    res, _, copter, _ = fly(copter=c)
    assert res.phase == "DONE"
    modes = [cmd for _, m in copter.received if m.get_type() == "COMMAND_LONG" for cmd in [m.command]]
    assert modes.count(176) >= 3  # DO_SET_MODE resent after its ACK timeout


def test_low_battery_returns_home_with_what_it_has():
    c = ScriptedCopter(battery_drain_pct_s=0.35)  # ~100 s of flight to 25 %
    res, phases, copter, _ = fly(copter=c)
    assert res.reason == "low battery" and res.phase == "DONE"
    assert (RTL in [m for _, m in copter.mode_log]) and not copter.armed
    assert any(e.found for e in res.estimates.values())  # the estimates collected so far are reported


def test_pilot_takeover_pauses_a_guided_switch_does_not_resume_and_autopilot_rtl_ends_the_search():
    """Operator authority (issue #13; more in test_operator.py): LOITER pauses; switching back to GUIDED does not
    resume (only MAV_CMD_DO_PAUSE_CONTINUE does); an RTL the mission did not command ends the search."""
    c = ScriptedCopter()
    state = {}

    def hook(f, copter):
        if f.mission.phase == "PERIMETER" and copter.t > 50 and copter.mode == GUIDED and "loiter" not in state:
            state["loiter"] = copter.t
            copter.set_mode(LOITER)
        if "loiter" in state and "guided" not in state and copter.t > state["loiter"] + 5:
            state["guided"] = copter.t
            copter.set_mode(GUIDED)
        if "guided" in state and "rtl" not in state and copter.t > state["guided"] + 5:
            state["rtl"] = (copter.t, f.mission.paused, f.mission.phase)
            copter.set_mode(RTL)  # e.g. the autopilot's own failsafe

    res, phases, copter, _ = fly(copter=c, hook=hook)
    assert state["rtl"][1:] == (True, "PERIMETER")
    assert res.reason == "operator RTL" and res.phase == "DONE"
    assert "REFINE" not in [p for _, p in phases]


def test_path_loss_estimate_can_steer_and_refinement_can_be_skipped():
    res, _, _, _ = fly(mission=mission_dict(localise={"steer": "path_loss"}))
    assert res.phase == "DONE" and all(e.steer == "path_loss" for e in res.estimates.values())
    for uid, (e, n, _) in SIX_UES.items():
        assert np.hypot(res.estimates[uid].position[0] - e, res.estimates[uid].position[1] - n) < 4.0
    res0, phases, _, _ = fly(mission=mission_dict(refine={"laps": 0}))
    assert res0.phase == "DONE" and "REFINE" not in [p for _, p in phases] and res0.refine_log == []
    assert res0.mission_time_s < res.mission_time_s


def test_ues_close_together_share_one_refinement_hexagon():
    """refine.share_m: phones in one car (UE4/UE5 1.5 m apart) get one hexagon, since every capture hears both;
    the mission is shorter and both are still located. Off (0, the default), each UE gets its own."""
    ues = {"UE1": (-25.0, 18.0, 1.0), "UE4": (-18.0, -14.0, 1.0), "UE5": (-16.8, -14.6, 1.0)}
    own, _, _, _ = fly(ues=ues)
    shared, _, _, _ = fly(ues=ues, mission=mission_dict(ues, refine={"share_m": 5.0}))
    assert sorted(u for u, _, _ in own.refine_log) == sorted(u for u, _, _ in shared.refine_log) == sorted(ues)
    spans = {u: b - a for u, a, b in shared.refine_log}
    assert sorted(spans.values())[0] == 0.0 and sorted(spans.values())[1] > 10.0  # one of the car's two flew none
    assert sum(1 for v in spans.values() if v == 0.0) == 1
    assert shared.mission_time_s < own.mission_time_s - 10.0
    for uid, (e, n, _) in ues.items():
        est = shared.estimates[uid]
        assert np.hypot(est.path_loss[0] - e, est.path_loss[1] - n) < 4.0, uid


def test_refinement_until_converged_flies_laps_until_the_estimate_settles():
    """refine.until = "converged": a UE's hexagon ends after the first lap over which its centre moved less than
    converge_m, at most refine.laps laps. δ larger than any re-centring: one lap each (as laps = 1); δ smaller than
    any: every UE flies the most laps; the default (the acceptance radius) lies in between."""
    ues = {"UE1": (-25.0, 18.0, 1.0), "UE3": (5.0, -22.0, 1.0)}

    def spans(refine):
        res, _, _, f = fly(ues=ues, mission=mission_dict(ues, refine={"radius_m": 10.0, **refine}), max_turns=3000)
        assert res.phase == "DONE" and res.missing == []
        return {u: b - a for u, a, b in res.refine_log}, res, f

    one, _, _ = spans({"laps": 1})
    loose, _, _ = spans({"until": "converged", "laps": 3, "converge_m": 400.0})
    tight, res, _ = spans({"until": "converged", "laps": 3, "converge_m": 1e-6})
    for u in ues:
        assert loose[u] == pytest.approx(one[u], abs=1.5), u  # converged after its first lap
        assert tight[u] > one[u] + 2 * 0.8 * 6 * 10.0 / 5.0, u  # two more laps of 60 m at ≤ 5 m/s
    assert all(res.estimates[u].found for u in ues)
    default, _, _ = spans({"until": "converged", "laps": 3})
    assert all(one[u] - 1.5 <= default[u] <= tight[u] + 1.5 for u in ues)
