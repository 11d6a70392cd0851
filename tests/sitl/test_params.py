"""sitl.params: the ArduCopter parameter table as data, its consistency, and every parameter read back over MAVLink.

The data file was verified against ArduPilot's 4.6 source (its ``how_read`` names the repository and commit); that
cannot be repeated offline, so here it is checked for internal consistency, for the values the verification
fixed, and against what the vehicle sends.
"""

from __future__ import annotations

import json
import time
from importlib import resources

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as M

from sitl import params as P
from sitl.params import ALIASES, INT_LIMITS, PARAM_SPECS, Params, ParamSpec
from sitl.sensors import SensorConfig
from sitl.vehicle import SitlVehicle
from tools import scenario as sc

HOME = (45.4642, 9.19, 120.0)
DATA = json.loads(resources.files("sitl").joinpath("ardupilot_params.json").read_text(encoding="utf-8"))
ROWS = {r["name"]: r for r in DATA["params"]}
# parameters SitlVehicle sets from the battery pack (docs/parameters.md)
FROM_PACK = {"BATT_CAPACITY", "BATT_ARM_VOLT", "BATT_LOW_VOLT", "BATT_CRT_VOLT"}


def test_the_data_names_one_release_and_a_source_for_every_parameter():
    assert DATA["release"] == "ArduCopter V4.6.3" and DATA["tag"] == "Copter-4.6.3"
    assert P.FIRMWARE_VERSION == (4 << 24) | (6 << 16) | (3 << 8) | 255  # FIRMWARE_VERSION_TYPE_OFFICIAL
    for name, r in ROWS.items():
        assert r["source"].startswith(("ArduCopter/", "libraries/")) and r["source"].endswith(".cpp"), name
        assert r["doc"], name
    # the names of this release, not 4.7's or older ones
    for gone in ("SYSID_THISMAV_X", "MAV_SYSID", "MAV_GCS_SYSID", "GPS_TYPE", "MAV1_EXTRA1"):
        assert gone not in ROWS
    assert {"SYSID_THISMAV", "SYSID_MYGCS", "GPS1_TYPE", "SR0_EXTRA1"} <= set(ROWS)


@pytest.mark.parametrize("name", sorted(ROWS))
def test_each_entry_is_consistent(name):
    r = ROWS[name]
    lo, hi = r["range"]
    assert lo <= hi
    value = r.get("vehicle", r["default"])
    spec = PARAM_SPECS[name]
    assert spec.mav_param_type == P.MAV_PARAM_TYPES[r["type"]]
    if r["type"] == "REAL32":
        assert not spec.integer
    else:  # integer types: integer default and range that fit the type
        tlo, thi = INT_LIMITS[r["type"]]
        assert spec.integer and float(r["default"]).is_integer() and float(value).is_integer()
        assert tlo <= lo <= hi <= thi and tlo <= r["default"] <= thi
    if r.get("fixed"):
        assert spec.lo == spec.hi == value
    else:
        assert lo <= r["default"] <= hi and spec.default == value


def test_ardupilot_defaults_the_issue_found_different():
    """The values a real ArduCopter reports where the old table differed (FS_*, BATT_FS_*, WPNAV, RTL, gains)."""
    d = {k: r["default"] for k, r in ROWS.items()}
    assert (d["FS_GCS_ENABLE"], d["BATT_FS_LOW_ACT"], d["BATT_FS_CRT_ACT"]) == (0, 0, 0)
    assert (d["WPNAV_SPEED"], d["RTL_LOIT_TIME"], d["FS_OPTIONS"], d["FS_THR_ENABLE"]) == (1000, 5000, 16, 1)
    assert (d["ATC_RAT_RLL_P"], d["ATC_RAT_RLL_I"], d["ATC_RAT_RLL_D"]) == (0.135, 0.135, 0.0036)
    assert (d["PSC_VELZ_P"], d["PSC_VELZ_I"], d["FENCE_TYPE"], d["FENCE_ACTION"]) == (5.0, 0.0, 7, 1)
    t = {k: r["type"] for k, r in ROWS.items()}
    assert (t["ANGLE_MAX"], t["LAND_SPEED"], t["RTL_ALT"], t["FS_GCS_ENABLE"]) == ("INT16", "INT16", "INT32", "INT8")


def test_values_the_source_check_fixed():
    """ArduPilot-4.6 @ 1ebd4d996e: @Range, AP_Param class and copter.parm values where the first table was wrong."""
    assert DATA["source_commit"] == "1ebd4d996e8b6bbeb1462a9655c00aa861d5beef" and "1ebd4d996e" in DATA["how_read"]
    rng = {k: tuple(r["range"]) for k, r in ROWS.items()}
    assert rng["ATC_ANG_RLL_P"] == (3.0, 12.0) and rng["WPNAV_SPEED"] == (10, 2000) and rng["RTL_ALT"] == (30, 300000)
    assert rng["PSC_POSZ_P"] == (1.0, 3.0) and rng["ARMING_CHECK"] == (0, 2**20 - 1) and rng["BATT_MONITOR"] == (0, 29)
    assert ROWS["RTL_ALT_FINAL"]["type"] == "INT16" and ROWS["SR0_EXTRA1"]["units"] == ""
    assert ROWS["FORMAT_VERSION"]["default"] == 0 and ROWS["FORMAT_VERSION"]["vehicle"] == 120
    sitl = {k: r["sitl_parm"] for k, r in ROWS.items() if "sitl_parm" in r}
    assert sitl == {"ATC_RAT_YAW_P": 0.3, "ATC_RAT_YAW_I": 0.02, "MOT_THST_HOVER": 0.39, "BATT_MONITOR": 4,
                    "FENCE_RADIUS": 150, "FRAME_CLASS": 1, "FRAME_TYPE": 0}
    assert all(v != ROWS[k]["default"] for k, v in sitl.items())


def test_aliases_and_extra_specs():
    assert ALIASES["MAV_GCS_SYSID"] == "SYSID_MYGCS" and ALIASES["GPS_TYPE"] == "GPS1_TYPE"
    p = Params({"MAV_SYSID": 7, "MAV1_POSITION": 4})
    assert p["SYSID_THISMAV"] == 7 and p["SR0_POSITION"] == 4 and "MAV_SYSID" in p
    sim = {"SIM_GPS1_ENABLE": ParamSpec(1, 0, 1, True, "GNSS on", "INT8")}
    p = Params({"SIM_GPS1_ENABLE": 0}, extra_specs=sim)
    assert p["SIM_GPS1_ENABLE"] == 0 and p.names[-1] == "SIM_GPS1_ENABLE" and p.mav_type("SIM_GPS1_ENABLE") == 2
    assert ParamSpec(1.0, 0.0, 2.0).mav_param_type == M.MAV_PARAM_TYPE_REAL32  # positional, as before
    assert ParamSpec(1, 0, 2, True).mav_param_type == M.MAV_PARAM_TYPE_INT32
    with pytest.raises(ValueError, match="already an ArduCopter parameter"):
        Params(extra_specs={"RTL_ALT": ParamSpec(1, 0, 2)})
    assert p.set("FRAME_CLASS", 2)[0] is False and p["FRAME_CLASS"] == 1  # fixed facts of this vehicle


def test_scenario_uav_params_are_validated_by_name_and_range():
    base = (sc.resolve("ci_smoke")).read_text()
    s = sc.loads(base.replace("[uav]", "[uav]\nparams = { WPNAV_SPEED = 500, MAV_GCS_SYSID = 250 }", 1))
    assert dict(s.uav.params) == {"WPNAV_SPEED": 500.0, "SYSID_MYGCS": 250.0}
    with pytest.raises(sc.ScenarioError, match=r"uav\.params\.WPNAV_SPED.*did you mean 'WPNAV_SPEED'"):
        sc.loads(base.replace("[uav]", "[uav]\nparams = { WPNAV_SPED = 500 }", 1))
    with pytest.raises(sc.ScenarioError, match=r"uav\.params\.FS_GCS_ENABLE.*≤ 7"):
        sc.loads(base.replace("[uav]", "[uav]\nparams = { FS_GCS_ENABLE = 9 }", 1))
    with pytest.raises(sc.ScenarioError, match="integer"):
        sc.loads(base.replace("[uav]", "[uav]\nparams = { FS_GCS_ENABLE = 1.5 }", 1))


def test_every_parameter_read_back_over_mavlink_with_its_default_and_type():
    """PARAM_REQUEST_LIST from pymavlink against a SitlVehicle on a free TCP port."""
    v = SitlVehicle(HOME, np.random.default_rng(2), tcp_port=0, sensors=SensorConfig.ideal())
    host, port = v.addresses["tcp"]
    conn = mavutil.mavlink_connection(f"tcp:{host}:{port}", source_system=255, source_component=190)
    try:
        got, t_sim, t_end = {}, 0.0, time.monotonic() + 30.0
        conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        v.advance_to(0.1)
        conn.mav.param_request_list_send(1, 1)
        while len(got) < len(v.params.names) and time.monotonic() < t_end:
            t_sim += 0.05
            v.advance_to(t_sim)
            while (m := conn.recv_match(type="PARAM_VALUE", blocking=False)) is not None:
                got[m.param_id] = m
        assert set(got) == set(v.params.names)
        bc = v.flight_model.battery_config
        pack = {"BATT_CAPACITY": round(bc.capacity_mah), "BATT_ARM_VOLT": 3.55 * bc.cells,
                "BATT_LOW_VOLT": 3.5 * bc.cells, "BATT_CRT_VOLT": 3.35 * bc.cells}
        assert set(ROWS) <= set(got)  # ArduCopter's table first, then SITL's SIM_* and the pilot extras
        for name, m in got.items():
            assert m.param_count == len(v.params.names) and v.params.names[m.param_index] == name
            if name not in ROWS:
                assert m.param_value == pytest.approx(v.params.specs[name].default, rel=1e-6) or name in (
                    "SIM_BATT_VOLTAGE", "SIM_BATT_CAP_AH"), name  # those two follow the pack
                continue
            r = ROWS[name]
            want = pack[name] if name in FROM_PACK else r.get("vehicle", r["default"])
            assert m.param_type == P.MAV_PARAM_TYPES[r["type"]], name
            assert m.param_value == pytest.approx(want, rel=1e-6), name
    finally:
        conn.close()
        v.close()
