"""Operator authority against the built-in SITL (sitl.vehicle.SitlVehicle: the JSBSim F450 and the
ArduCopter-like autopilot), a ground station beside onboard on the same routed link (tests/onboard/sitl_rig.py)."""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from onboard.flight import Flight
from onboard.mission_config import MissionConfig
from tests.onboard.sitl_rig import HOME, SitlRig, SitlSdr
from tests.onboard.test_flight_peer import SIX_UES, SyntheticReceiver, mission_dict

GUIDED, LOITER = 4, 5


def fly_sitl(hook, params=None, max_turns=1500):
    rig = SitlRig(params=params)
    d = mission_dict(area={"centre": [HOME[0], HOME[1]], "extent_m": [100.0, 80.0]})
    cfg = MissionConfig.from_dict(d)
    sdr = SitlSdr(rig, HOME[:2])
    f = Flight(sdr, rig.url, cfg, receiver=SyntheticReceiver(sdr, SIX_UES))
    try:
        while f.turn < max_turns and f.step():
            hook(f, rig)
        res = f.close()
        rig.to_vehicle()  # what onboard sent on its last turn
    finally:
        rig.close()
    return res, rig, f


def sent(rig, mtype, a=-1.0, b=1e9):
    return [(t, m) for t, m in rig.gcs_view if m.get_type() == mtype and a < t < b]


@pytest.mark.slow
def test_sitl_loiter_fly_here_resume_and_the_ground_station_sees_the_mission():
    s = {}

    def hook(f, rig):
        m = f.mission
        if "loiter" not in s and m.phase == "PERIMETER" and rig.t > 15 + f.mission.t_armed:
            s["loiter"] = rig.t
            rig.set_mode(LOITER)
        elif "loiter" in s and "here" not in s and rig.t > s["loiter"] + 10:
            s["here"] = rig.t
            lat, lon = f.cfg.area.to_geodetic(40.0, -30.0)
            rig.reposition(float(lat), float(lon), 25.0)
        elif "here" in s and "resume" not in s and rig.t > s["here"] + 30:
            s.update(resume=rig.t, at=rig.enu(HOME[:2]), paused=m.paused, mode=rig.v.autopilot.mode)
            rig.pause_continue(1)

    res, rig, f = fly_sitl(hook)
    assert s["paused"] and s["mode"] == "GUIDED"  # "fly here" put the autopilot in GUIDED: still paused
    assert np.hypot(s["at"][0] - 40.0, s["at"][1] + 30.0) < 3.0  # it flew where the operator said
    assert sent(rig, "SET_POSITION_TARGET_GLOBAL_INT", s["loiter"] + 1.0, s["resume"]) == []
    modes = [m.param2 for _, m in sent(rig, "COMMAND_LONG") if m.command == mav.MAV_CMD_DO_SET_MODE]
    assert modes.count(GUIDED) == 2  # once before arming, once on the resume
    (_, ack), = [(t, m) for t, m in sent(rig, "COMMAND_ACK") if m.command == mav.MAV_CMD_DO_PAUSE_CONTINUE]
    assert ack.result == mav.MAV_RESULT_ACCEPTED and (ack.target_system, ack.target_component) == (255, 190)
    assert res.phase == "DONE" and res.reason == "complete" and res.missing == []
    first = res.operator_actions[0]
    assert (first["action"], first["mode"], first["by"]) == ("mode", "LOITER", "gcs 255/190")
    # what a ground station sees of the mission, in stock messages from compid 191
    texts = [m.text for _, m in sent(rig, "STATUSTEXT")]
    assert "SRS: paused: LOITER by gcs 255/190" in texts and "SRS: resumed by gcs 255/190" in texts
    assert all(m.get_srcComponent() == 191 for _, m in sent(rig, "NAMED_VALUE_INT"))
    names = {m.name for _, m in sent(rig, "NAMED_VALUE_INT")} | {m.name for _, m in sent(rig, "NAMED_VALUE_FLOAT")}
    assert {"SRS_PHASE", "SRS_PROG", "SRS_FOUND", "SRS_PAUSE", "U1_LAT", "U1_LON", "U1_N", "U1_A95"} <= names


@pytest.mark.slow
def test_sitl_battery_failsafe_rtl_ends_the_search_and_never_rearms():
    s = {}

    def hook(f, rig):
        if "fs" not in s and f.mission.phase == "PERIMETER":
            s["fs"] = rig.t
            rig.param_set("BATT_LOW_VOLT", 30.0)  # a 4S pack is below this: the battery failsafe, its RTL

    res, rig, f = fly_sitl(hook, params={"BATT_FS_LOW_ACT": 2})
    assert res.phase == "DONE" and res.reason == "operator RTL"
    arms = [t for t, m in sent(rig, "COMMAND_LONG") if m.command == mav.MAV_CMD_COMPONENT_ARM_DISARM]
    assert arms and max(arms) < s["fs"] and not rig.v.autopilot.armed  # landed, disarmed, never armed again
    assert f.turn < 400
    rtl = [m for _, m in sent(rig, "COMMAND_LONG") if m.command == mav.MAV_CMD_DO_SET_MODE and m.param2 == 6]
    assert rtl == []  # the autopilot's RTL, never re-sent by onboard
    fs = res.operator_actions[0]
    assert (fs["mode"], fs["by"]) == ("RTL", "autopilot") and "Battery Failsafe" in fs["detail"]
