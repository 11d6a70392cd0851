"""Operator authority (issue #13): pause on a mode the mission did not command, explicit resume by
MAV_CMD_DO_PAUSE_CONTINUE to compid 191, frozen timers, operator RTL/LAND ends the search, no re-arm loops.

Flown by Flight against the scripted ArduCopter-like peer (test_flight_peer.py); the operator acts on the peer
(its mode, as a ground station or the RC would) and sends commands to onboard as the router delivers them.
"""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from onboard.log import iter_topic
from onboard.mission import PHASES
from tests.onboard.test_flight_peer import GUIDED, LAND, LOITER, RTL, ScriptedCopter
from tests.onboard.test_mission import fly


def onboard_modes(copter, after=-1.0):
    """(t, mode) of every DO_SET_MODE onboard sent after copter time ``after``."""
    return [(t, int(m.param2)) for t, m in copter.from_onboard("COMMAND_LONG")
            if m.command == mav.MAV_CMD_DO_SET_MODE and t > after]  # fmt: skip


def onboard_commands(copter, command, after=-1.0):
    return [t for t, m in copter.from_onboard("COMMAND_LONG") if m.command == command and t > after]


def targets(copter, a, b):
    return [(t, m) for t, m in copter.from_onboard("SET_POSITION_TARGET_GLOBAL_INT") if a < t < b]


def acks(copter, command=mav.MAV_CMD_DO_PAUSE_CONTINUE):
    return [(t, m.result, m.target_system, m.target_component) for t, m in copter.from_onboard("COMMAND_ACK")
            if m.command == command]  # fmt: skip


def texts(copter):
    return [(t, m.severity, m.text) for t, m in copter.from_onboard("STATUSTEXT")]


def test_loiter_before_arming_pauses_and_nothing_is_armed_until_resumed():
    s = {}

    def hook(f, c):
        if "loiter" not in s and f.mission.phase == "WAIT_GNSS":
            s["loiter"] = c.t
            c.set_mode(LOITER)  # the operator, before the mission ever commanded anything
        if "loiter" in s and "resume" not in s and c.t > s["loiter"] + 60:
            s["paused"] = (f.mission.paused, f.mission.phase, c.armed)
            s["resume"] = c.t
            c.pause_continue(1)

    res, phases, c, f = fly(hook=hook)
    assert s["paused"] == (True, s["paused"][1], False) and s["paused"][1] in ("WAIT_GNSS", "GUIDED")
    # nothing commanded while paused: no GUIDED, no arming, no take-off (the "GUIDED + arm 10 s later")
    assert [t for t, _ in onboard_modes(c) if s["loiter"] < t < s["resume"]] == []
    assert [t for t in onboard_commands(c, mav.MAV_CMD_COMPONENT_ARM_DISARM) if t < s["resume"]] == []
    assert c.mode_log[0] == (s["loiter"], LOITER)
    # the explicit resume: ACK ACCEPTED to the ground station that sent it, then GUIDED, arm, the whole mission
    (t_ack, result, ts, tc), = acks(c)
    assert result == mav.MAV_RESULT_ACCEPTED and (ts, tc) == (255, 190) and t_ack >= s["resume"]
    assert onboard_modes(c, s["resume"])[0][1] == GUIDED
    assert res.phase == "DONE" and res.reason == "complete" and res.missing == []
    actions = [(a["action"], a["mode"]) for a in res.operator_actions]
    assert actions[:2] == [("mode", "LOITER"), ("resume", "LOITER")]
    events = [e["event"] for e in res.timeline]
    assert events.index("pause") < events.index("resume")
    # the pause did not eat the arming timeout: the mission clock stood still for the minute of LOITER
    assert f.mission.mt < f.clock.now - 55.0


def test_takeover_in_refinement_freezes_timers_and_fly_here_stays_the_operators():
    s = {}

    def hook(f, c):
        m = f.mission
        if "loiter" not in s and m.phase == "REFINE" and m.refining is not None and c.mode == GUIDED:
            s.update(loiter=c.t, ue=m.refining, mt=m.mt, k=m._k)
            c.set_mode(LOITER)
        elif "loiter" in s and "here" not in s and c.t > s["loiter"] + 20:
            s["here"] = c.t
            c.reposition(45.0, 35.0, 25.0)  # "fly here" in GUIDED, e.g. from QGroundControl's map
        elif "here" in s and "resume" not in s and c.t > s["loiter"] + 200:  # longer than refine.timeout_s
            s.update(resume=c.t, pos=c.pos.copy(), still=(m.paused, m.refining, m.phase), mt_pause=m.mt)
            c.pause_continue(1)

    res, phases, c, f = fly(hook=hook, max_turns=2000)
    # paused all along: the GUIDED switch of "fly here" did not resume, no target or mode was sent
    assert s["still"] == (True, s["ue"], "REFINE")
    assert targets(c, s["loiter"] + 1.0, s["resume"]) == []
    assert [t for t, _ in onboard_modes(c) if s["loiter"] < t < s["resume"]] == []
    assert np.hypot(s["pos"][0] - 45.0, s["pos"][1] - 35.0) < 0.5  # the copter flew where the operator said
    # timers froze: ≤ 1 s of mission clock during 200 s of pause, and the refinement did not time out
    assert s["mt_pause"] - s["mt"] <= 1.5
    (t_ack, result, *_), = acks(c)
    assert result == mav.MAV_RESULT_ACCEPTED
    assert onboard_modes(c, s["resume"])[0][1] == GUIDED
    spans = {u: (a, b) for u, a, b in res.refine_log}
    a, b = spans[s["ue"]]
    assert b - a > 200.0  # its hexagon went on after the pause (timeout_s 150 would have cut it at 150 s)
    assert res.phase == "DONE" and res.reason == "complete" and res.missing == []
    assert sorted(spans) == sorted(res.estimates)
    actions = [(a["action"], a["mode"]) for a in res.operator_actions]
    assert ("mode", "LOITER") in actions and ("mode", "GUIDED") in actions and actions[-1][0] == "resume"


def test_operator_rtl_ends_the_search_is_never_resent_and_resume_continues():
    s = {}

    def hook(f, c):
        m = f.mission
        if "rtl" not in s and m.phase == "PERIMETER" and c.t > 60:
            s["rtl"] = c.t
            c.set_mode(RTL)
        elif "rtl" in s and "loiter" not in s and c.t > s["rtl"] + 5:
            s.update(loiter=c.t, during=(m.phase, m.reason, m.final))
            c.set_mode(LOITER)  # the operator hands back… to LOITER first (the RTL re-sent at +3 s)
        elif "loiter" in s and "guided" not in s and c.t > s["loiter"] + 10:
            s["guided"] = c.t
            c.set_mode(GUIDED)  # … then GUIDED (the RTL re-sent 1 s later)
        elif "guided" in s and "resume" not in s and c.t > s["guided"] + 10:
            s["resume"] = c.t
            c.pause_continue(1)

    res, phases, c, f = fly(hook=hook)
    assert s["during"] == ("RTL", "operator RTL", True)
    assert [m for t, m in onboard_modes(c) if t > s["rtl"] - 1.0 and t < s["resume"]] == []
    assert onboard_modes(c, s["resume"])[0][1] == GUIDED
    names = [p for _, p in phases]
    assert names.count("PERIMETER") == 2 and names[-3:] == ["REFINE", "RTL", "DONE"]
    assert res.phase == "DONE" and res.reason == "complete" and res.missing == []
    ended = [e for e in res.timeline if e["event"] == "search_ended"]
    assert len(ended) == 1 and ended[0]["detail"].startswith("operator RTL")
    assert [(a["action"], a["mode"]) for a in res.operator_actions] == [
        ("mode", "RTL"), ("mode", "LOITER"), ("mode", "GUIDED"), ("resume", "GUIDED")]


def test_resume_after_operator_rtl_is_denied_on_low_battery_and_the_reason_stays():
    s = {}

    def hook(f, c):
        if "rtl" not in s and f.mission.phase == "PERIMETER" and c.t > 60:
            s["rtl"] = c.t
            c.set_mode(RTL)
        elif "rtl" in s and "resume" not in s and c.t > s["rtl"] + 4:
            s["resume"] = c.t
            c.battery = 20.0  # below safety.battery_rtl_percent (25)
            c.drain = 0.0
            c.pause_continue(1)

    res, _, c, _ = fly(hook=hook)
    (_, result, *_), = acks(c)
    assert result == mav.MAV_RESULT_DENIED
    assert any("resume denied: battery 20%" in text for _, _, text in texts(c))
    assert res.phase == "DONE" and res.reason == "operator RTL"
    assert [m for t, m in onboard_modes(c) if t > s["rtl"]] == []


@pytest.mark.parametrize("phase", ["TAKEOFF", "PERIMETER"])
def test_failsafe_landing_never_loops_rearming(phase):
    s = {}

    def hook(f, c):
        if "fs" not in s and f.mission.phase == phase and c.pos[2] > 3.0:
            s["fs"] = c.t
            c.text(2, "GCS Failsafe")
            c.set_mode(LAND)  # the autopilot's own failsafe: lands and disarms

    res, phases, c, f = fly(hook=hook)
    assert res.phase == "DONE" and res.reason == "operator LAND"
    assert len(onboard_commands(c, mav.MAV_CMD_COMPONENT_ARM_DISARM)) == 1  # the one arming, never again
    assert not c.armed and c.pos[2] == 0.0
    assert f.turn < 400  # over once landed, not looping until a time limit
    fs = res.operator_actions[0]
    assert (fs["action"], fs["mode"], fs["by"], fs["detail"]) == ("mode", "LAND", "autopilot", "GCS Failsafe")


def test_autopilot_disarm_before_take_off_rearms_at_most_max_rearm_times():
    c = ScriptedCopter()
    c.handle_orig = c.handle

    def no_takeoff(m):  # a vehicle that never takes off: ArduCopter disarms it after 10 s on the ground
        if m.get_type() == "COMMAND_LONG" and m.command == mav.MAV_CMD_NAV_TAKEOFF:
            return
        c.handle_orig(m)

    c.handle = no_takeoff
    res, _, c, _ = fly(copter=c)
    from onboard.operator import MAX_REARM

    assert res.phase == "ABORTED" and res.reason == f"disarmed before take-off ({MAX_REARM + 1} times)"
    assert len(onboard_commands(c, mav.MAV_CMD_COMPONENT_ARM_DISARM)) == MAX_REARM + 1


def test_pause_command_holds_where_it_is_and_reports_it():
    s = {}

    def hook(f, c):
        if "pause" not in s and f.mission.phase == "PERIMETER" and c.t > 60:
            s["pause"] = c.t
            c.pause_continue(0)
        elif "pause" in s and "resume" not in s and c.t > s["pause"] + 30:
            s.update(resume=c.t, paused=f.mission.paused, pos=c.pos.copy())
            c.pause_continue(1, target_component=0)  # broadcast to the vehicle, as MAVProxy's `long` sends it

    res, _, c, _ = fly(hook=hook)
    assert s["paused"] and [r for _, r, *_ in acks(c)] == [0, 0]
    held = targets(c, s["pause"], s["resume"])
    assert len(held) == 1  # one hold target where it was, then nothing
    lat, lon = c.latlon(*s["pos"][:2])
    assert abs(held[0][1].lat_int * 1e-7 - lat) < 2e-5 and abs(held[0][1].lon_int * 1e-7 - lon) < 3e-5
    pause_flags = [(t, m.value) for t, m in c.from_onboard("NAMED_VALUE_INT") if m.name == "SRS_PAUSE"]
    assert {v for t, v in pause_flags if s["pause"] + 2 < t < s["resume"]} == {1}
    assert {v for t, v in pause_flags if t > s["resume"] + 2} == {0}
    sev = {text: severity for _, severity, text in texts(c)}
    assert sev["SRS: paused by gcs 255/190"] == mav.MAV_SEVERITY_NOTICE
    assert sev["SRS: resumed by gcs 255/190"] == mav.MAV_SEVERITY_NOTICE
    assert res.phase == "DONE" and res.reason == "complete"


def test_commands_to_others_and_acks_to_others_are_ignored():
    s = {}

    def hook(f, c):
        if "x" not in s and f.mission.phase == "CENTRE":
            s["x"] = c.t
            # the router shows onboard what others exchange: a GCS's command to the autopilot and its answer
            c.gcs_send(mav.MAVLink_command_long_message(1, 1, mav.MAV_CMD_DO_PAUSE_CONTINUE, 0, 0, 0, 0, 0, 0, 0, 0))
            c.send(mav.MAVLink_command_ack_message(mav.MAV_CMD_DO_SET_MODE, mav.MAV_RESULT_DENIED, 0, 0, 255, 190))
            c.gcs_send(mav.MAVLink_command_long_message(1, 191, mav.MAV_CMD_DO_SET_HOME, 0, 1, 0, 0, 0, 0, 0, 0))

    res, _, c, f = fly(hook=hook)
    assert acks(c) == [] and not any(a["action"].startswith("pause") for a in res.operator_actions)
    (_, result, *_), = acks(c, mav.MAV_CMD_DO_SET_HOME)
    assert result == mav.MAV_RESULT_UNSUPPORTED
    assert res.phase == "DONE" and res.reason == "complete"


def test_statustext_and_named_values_report_the_mission():
    res, phases, c, f = fly()
    tx = texts(c)
    assert all(text.startswith("SRS: ") and len(text) <= 50 for _, _, text in tx)
    by_text = {text: sev for _, sev, text in tx}
    for p in ("PERIMETER", "REFINE"):
        assert by_text[f"SRS: {p}"] == mav.MAV_SEVERITY_INFO
    assert by_text["SRS: DONE, 6/6 found (complete)"] == mav.MAV_SEVERITY_INFO
    found = [text for _, _, text in tx if text.endswith("meas)")]
    assert len(found) == 6 and "SRS: U1 UE1 found" in "".join(found)
    finals = [text for _, _, text in tx if " final " in text]
    assert len(finals) == 6
    ints = {}
    for t, m in c.from_onboard("NAMED_VALUE_INT"):
        ints.setdefault(m.name, []).append((t, m.value))
    floats = {}
    for t, m in c.from_onboard("NAMED_VALUE_FLOAT"):
        floats.setdefault(m.name, []).append((t, m.value))
    assert all(len(n) <= 10 for n in list(ints) + list(floats))
    # the mission at 1 Hz of vehicle time
    ph = ints["SRS_PHASE"]
    span = ph[-1][0] - ph[0][0]
    assert len(ph) == pytest.approx(span, rel=0.05)
    assert PHASES.index("PERIMETER") in {v for _, v in ph} and PHASES.index("REFINE") in {v for _, v in ph}
    prog = [v for _, v in floats["SRS_PROG"]]
    assert prog == sorted(prog) and prog[-1] >= 95.0
    assert max(v for _, v in ints["SRS_FOUND"]) == 6
    # UE1's estimate, its 95 % ellipse from the path-loss covariance, its measurement count
    lat, lon = ints["U1_LAT"][-1][1] * 1e-7, ints["U1_LON"][-1][1] * 1e-7
    e, n = c.enu(lat, lon)
    est = res.estimates["UE1"]
    assert np.hypot(e - est.position[0], n - est.position[1]) < 3.0
    assert 0 < floats["U1_B95"][-1][1] <= floats["U1_A95"][-1][1] < 20.0 and 0 <= floats["U1_ORI"][-1][1] < 180
    assert ints["U1_N"][-1][1] > 100
    # each found UE's block in turn: UE k every ~6 s once all six are found
    t1 = [t for t, _ in ints["U1_LAT"]]
    assert np.median(np.diff(t1[-10:])) == pytest.approx(6.0, abs=1.0)


def test_error_ellipse_axes_and_orientation():
    from onboard.gcs_mavlink import CHI2_95_2DOF, error_ellipse

    a, b, ori = error_ellipse([[4.0, 0.0], [0.0, 1.0]])  # σ_east 2 m, σ_north 1 m: major axis east
    assert a == pytest.approx(2.0 * np.sqrt(CHI2_95_2DOF)) and b == pytest.approx(np.sqrt(CHI2_95_2DOF))
    assert ori == pytest.approx(90.0)
    _, _, ori = error_ellipse([[2.0, 1.9], [1.9, 2.0]])  # along north-east
    assert ori == pytest.approx(45.0)
    assert error_ellipse(None) is None and error_ellipse([[np.nan, 0], [0, 1]]) is None


def test_operator_actions_and_the_timeline_are_in_flight_mcap(tmp_path):
    s = {}

    def hook(f, c):
        if "loiter" not in s and f.mission.phase == "CENTRE":
            s["loiter"] = c.t
            c.set_mode(LOITER)
        elif "loiter" in s and "resume" not in s and c.t > s["loiter"] + 8:
            s["resume"] = c.t
            c.pause_continue(1)

    res, _, c, _ = fly(hook=hook, log_path=tmp_path / "flight.mcap")
    logged = [m for _, m in iter_topic(tmp_path / "flight.mcap", "/operator")]
    assert logged == res.operator_actions and [a["action"] for a in logged] == ["mode", "resume"]
    assert logged[0]["mode"] == "LOITER" and logged[0]["by"] == "unknown"  # an RC switch: no GCS command seen
    (_, result), = list(iter_topic(tmp_path / "flight.mcap", "/result"))
    tl = result["timeline"]
    assert tl == res.timeline and result["operator_actions"] == res.operator_actions
    pause = next(e for e in tl if e["event"] == "pause")
    resume = next(e for e in tl if e["event"] == "resume")
    assert pause["phase"] == resume["phase"] == "CENTRE" and resume["t"] - pause["t"] == pytest.approx(8.0, abs=1.5)
    assert [e["phase"] for e in tl if e["event"] == "phase"][-1] == "DONE"
    # the ground-station reports are in /mavlink/out with everything else onboard sent
    out = {m["mavpackettype"] for _, m in iter_topic(tmp_path / "flight.mcap", "/mavlink/out")}
    assert {"STATUSTEXT", "NAMED_VALUE_INT", "NAMED_VALUE_FLOAT", "COMMAND_ACK"} <= out
    ins = [m for _, m in iter_topic(tmp_path / "flight.mcap", "/mavlink/in") if m["mavpackettype"] == "COMMAND_LONG"]
    assert [(m["srcSystem"], m["command"]) for m in ins] == [(255, mav.MAV_CMD_DO_PAUSE_CONTINUE)]


def test_authority_tells_its_own_modes_from_others_and_freezes_its_clock():
    from onboard.operator import Authority

    a = Authority()
    assert not a.ours("LOITER")  # nothing commanded: someone else's
    a.commanded("GUIDED")
    a.commanded("RTL")  # two commands between two HEARTBEATs
    assert a.ours("GUIDED") and a.ours("RTL")
    assert not a.ours("LOITER") and not a.ours("RTL")  # after a take-over even a mode once commanded is not ours
    assert a.tick(10.0) == 0.0 and a.tick(12.5) == 2.5
    a.paused = True
    assert a.tick(100.0) == 2.5  # paused: the mission clock stands still
    a.paused = False
    assert a.tick(101.0) == 3.5 and a.tick(100.5) == 3.5  # never backwards


def test_started_beside_a_flying_vehicle_it_waits_for_the_operator_then_climbs_by_position_target():
    c = ScriptedCopter()
    c.armed, c.t_armed, c.mode = True, 0.0, LOITER  # the pilot is flying it in LOITER when onboard starts
    c.pos[2] = 10.0
    s = {}

    def hook(f, c):
        if "resume" not in s and c.t > 30:
            s.update(resume=c.t, paused=f.mission.paused, sent=onboard_modes(c))
            c.pause_continue(1)

    res, phases, c, f = fly(copter=c, hook=hook)
    assert s["paused"] and s["sent"] == []  # nothing commanded to a vehicle the pilot flies
    assert onboard_commands(c, mav.MAV_CMD_COMPONENT_ARM_DISARM) == []  # already armed
    assert onboard_commands(c, mav.MAV_CMD_NAV_TAKEOFF) == []  # in the air: climbs with a position target
    assert res.phase == "DONE" and res.reason == "complete" and res.missing == []
    assert res.timeline[1]["event"] == "pause" and "armed in LOITER at start" in res.timeline[1]["detail"]


def test_loiter_during_the_missions_own_rtl_is_never_overridden():
    c = ScriptedCopter(battery_drain_pct_s=0.35)  # low battery: the mission itself commands RTL
    s = {}

    def hook(f, c):
        if "loiter" not in s and f.mission.phase == "RTL" and c.mode == RTL and c.pos[2] > 5:
            s["loiter"] = c.t
            c.set_mode(LOITER)  # the operator takes the return home over
        elif "loiter" in s and "land" not in s and c.t > s["loiter"] + 20:
            s.update(land=c.t, paused=f.mission.paused)
            c.set_mode(LAND)

    res, _, c, _ = fly(copter=c, hook=hook)
    assert s["paused"] and res.reason == "low battery" and res.phase == "DONE"
    assert [m for t, m in onboard_modes(c) if t > s["loiter"]] == []  # RTL never re-sent over the operator
    assert [(a["action"], a["mode"]) for a in res.operator_actions] == [("mode", "LOITER"), ("mode", "LAND")]
