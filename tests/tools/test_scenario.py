"""tools.scenario: the shipped scenarios load, the schema rejects bad input naming file and key, extends merges."""

from __future__ import annotations

import dataclasses
import json
import textwrap
from pathlib import Path

import numpy as np
import pytest

from tools import scenario as sc

MINIMAL = """
name = "mini"
seed = 4
[origin]
lat = 45.0
lon = 9.0
[gnb]
position = [100.0, 0.0, 20.0]
carrier_hz = 866e6
[[ue]]
id = "A"
position = [1.0, 2.0, 1.0]
srs = { n_cs = 0 }
[[ue]]
id = "B"
position = [-3.0, 4.0]
srs = { n_cs = 4 }
[mission]
area = { extent_m = [40.0, 30.0] }
"""


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / f"{name}.toml"
    p.write_text(textwrap.dedent(text))
    return p


@pytest.mark.parametrize("name", sc.available())
def test_shipped_scenarios_load(name):
    s = sc.load(name)
    assert s.name == name
    assert s.ues and len({u.id for u in s.ues}) == len(s.ues)
    json.dumps(s.to_dict())  # summary.json and the world log embed it
    m = s.mission_dict()
    assert [u["id"] for u in m["ue"]] == [u.id for u in s.ues]


def test_shipped_set_and_default():
    assert {"helifly_6ue", "rural_4ue", "urban_4ue", "sync_stress", "ci_smoke"} <= set(sc.available())
    assert sc.load().name == "helifly_6ue"


def test_helifly_matches_paper_section_vi():
    s = sc.load("helifly_6ue")
    assert s.gnb.carrier_hz == 866e6
    assert len(s.ues) == 6
    assert [u.placement for u in s.ues].count("car") == 3
    outdoor = [u for u in s.ues if u.placement == "outdoor"]
    assert len(outdoor) == 3 and all(abs(u.position[2] - 1.0) < 1e-9 for u in outdoor)
    assert all(u.power_dbm < 10 for u in s.ues)
    subbands = {}
    for u in s.ues:
        subbands.setdefault(u.srs["n_rrc"], set()).add(u.srs["n_cs"])
    assert len(subbands) == 2 and all(len(v) == 3 for v in subbands.values())
    assert s.radio.capture_interval_s == 1.0
    assert s.mission_dict()["radio"]["gain_db"] == 50.0


def test_rural_urban_match_section_va():
    for name, model in (("rural_4ue", "RMa"), ("urban_4ue", "UMa")):
        s = sc.load(name)
        m = s.mission_dict()
        assert s.environment.model == model
        assert s.gnb.carrier_hz == 2.4e9
        assert m["area"]["extent_m"] == [120.0, 80.0]
        assert m["flight"]["altitude_m"] == 25.0
        assert m["detection"] == {"m_th": 0.6, "gamma_th": 0.6}
        assert s.radio.noise_figure_db == 7.0
        assert len(s.ues) == 4 and len({tuple(sorted((k, v) for k, v in u.srs.items() if k != "n_cs"))
                                        for u in s.ues}) == 1
    assert sc.load("urban_4ue").environment.obstacles
    assert not sc.load("rural_4ue").environment.obstacles


@pytest.mark.parametrize("base", ["rural_4ue", "urban_4ue"])
def test_ideal_variants_differ_from_section_va_only_in_the_channel(base):
    """rural_4ue_ideal / urban_4ue_ideal: the §V-A set-up with no shadowing and isotropic UEs, and the physics
    estimator told so; everything else (UEs, SRS, area, flight, radio, buildings, seed) is the parent's."""
    ideal, parent = sc.load(f"{base}_ideal").to_dict(), sc.load(base).to_dict()
    assert ideal["environment"] == {**parent["environment"], "shadowing": False}
    assert all(u["antenna"] == {"kind": "isotropic", "orientation_deg": None} for u in ideal["ues"])
    assert [{**u, "antenna": None} for u in ideal["ues"]] == [{**u, "antenna": None} for u in parent["ues"]]
    loc = ideal["mission"]["localise"]
    assert loc == {**parent["mission"]["localise"], "ue_antenna": "isotropic"}
    same = set(parent) - {"name", "description", "source", "ues", "environment", "mission", "extends"}
    assert {k: ideal[k] for k in same} == {k: parent[k] for k in same}
    assert {k: v for k, v in ideal["mission"].items() if k not in ("name", "localise")} == \
        {k: v for k, v in parent["mission"].items() if k not in ("name", "localise")}


def test_minimal_defaults_and_frozen(tmp_path):
    s = sc.load(write(tmp_path, "mini", MINIMAL))
    assert s.seed == 4 and s.radio.capture_interval_s == 1.0 and s.environment.model == "RMa"
    assert s.environment.shadowing_anchor == "uav"
    assert s.ue("B").position == (-3.0, 4.0, 1.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.seed = 5  # type: ignore[misc]
    with pytest.raises(TypeError):
        s.ues[0].srs["n_cs"] = 3  # type: ignore[index]
    assert s.with_seed(9).seed == 9 and s.seed == 4
    m = s.mission_dict()
    assert m["area"]["centre"] == [45.0, 9.0] and m["radio"]["carrier_hz"] == 866e6
    m["area"]["centre"] = [0, 0]
    assert s.mission_dict()["area"]["centre"] == [45.0, 9.0]  # a copy each time


@pytest.mark.parametrize(
    ("edit", "key", "reason"),
    [
        (("power_dbm", "position = [1.0, 2.0, 1.0]", "position = [1.0, 2.0, 1.0]\npower_dbm = 30"), "ue[0].power_dbm",
         "must be ≤ 26"),
        (("typo", "[gnb]", "[gnb]\ncarrier = 1"), "gnb.carrier", "unknown key (did you mean 'carrier_hz'?)"),
        (("lat", "lat = 45.0", "lat = 95.0"), "origin.lat", "must be ≤ 90"),
        (("type", "seed = 4", 'seed = "four"'), "seed", "must be an integer"),
        (("dup", 'id = "B"', 'id = "A"'), "ue[1]", "repeats the id 'A'"),
        (("same srs", "n_cs = 4", "n_cs = 0"), "ue", "share the same SRS resource"),
        (("no mission", "[mission]\narea = { extent_m = [40.0, 30.0] }", ""), "mission", "is required"),
        (("interval", "[mission]", "[radio]\ncapture_interval_s = -1\n[mission]"), "radio.capture_interval_s",
         "must be ≥ 0"),
        (("los", "[mission]", '[environment]\nlos = "geometry"\n[mission]'), "environment.los",
         "must be one of"),
        (("autopilot", "[mission]", '[uav]\nautopilot = "px4"\n[mission]'), "uav.autopilot", "must be one of"),
        (("anchor", "[mission]", '[environment]\nshadowing_anchor = "gnb"\n[mission]'),
         "environment.shadowing_anchor", "must be one of 'uav', 'ue'"),
        (("path order", "position = [-3.0, 4.0]", "path = [[5.0, 0, 0, 1], [2.0, 1, 1, 1]]"), "ue[1].path",
         "times must increase"),
    ],
)
def test_errors_name_file_key_reason(tmp_path, edit, key, reason):
    label, old, new = edit
    assert old in MINIMAL, label
    p = write(tmp_path, "bad", MINIMAL.replace(old, new, 1))
    with pytest.raises(sc.ScenarioError) as exc:
        sc.load(p)
    assert exc.value.source == str(p)
    assert exc.value.key == key
    assert reason in exc.value.reason
    assert str(p) in str(exc.value) and key in str(exc.value)


def test_autopilot_switch_picks_the_vehicle(tmp_path, monkeypatch):
    from sitl.ardupilot.launcher import ArduCopterNotFound
    from tools import world

    assert sc.load(write(tmp_path, "mini", MINIMAL)).uav.autopilot == "builtin"
    text = MINIMAL.replace("[mission]", '[uav]\nautopilot = "ardupilot"\narducopter = "no/such/arducopter"\n[mission]')
    s = sc.load(write(tmp_path, "ap", text))
    assert (s.uav.autopilot, s.uav.arducopter) == ("ardupilot", "no/such/arducopter")
    monkeypatch.delenv("ARDUCOPTER", raising=False)
    with pytest.raises(ArduCopterNotFound, match="does not exist"):
        world.build_vehicle(s, np.random.default_rng(0))
    s = dataclasses.replace(s, uav=dataclasses.replace(s.uav, arducopter=None))
    with pytest.raises(ArduCopterNotFound, match="ARDUCOPTER"):
        world.build_vehicle(s, np.random.default_rng(0))


def test_bad_toml_and_missing_file(tmp_path):
    p = write(tmp_path, "broken", "name = \n")
    with pytest.raises(sc.ScenarioError, match="not valid TOML"):
        sc.load(p)
    with pytest.raises(sc.ScenarioError, match="no such scenario"):
        sc.load("does_not_exist_anywhere")


def test_extends_merges_tables_and_replaces_arrays(tmp_path):
    write(tmp_path, "base", MINIMAL)
    child = write(tmp_path, "child", """
        extends = "base"
        seed = 11
        [radio]
        capture_interval_s = "continuous"
        [mission]
        flight = { altitude_m = 30.0 }
        [[ue]]
        id = "C"
        position = [0.0, 0.0, 1.0]
    """)
    s = sc.load(child)
    assert s.name == "child" and s.extends == ("base",) and s.seed == 11
    assert s.radio.capture_interval_s == 0.0
    assert [u.id for u in s.ues] == ["C"]  # arrays replace
    m = s.mission_dict()
    assert m["area"]["extent_m"] == [40.0, 30.0] and m["flight"]["altitude_m"] == 30.0  # tables merge
    assert s.origin.lat_deg == 45.0


def test_extends_errors_cite_the_file_that_set_the_key(tmp_path):
    base = write(tmp_path, "base", MINIMAL.replace("lat = 45.0", "lat = 145.0"))
    child = write(tmp_path, "child", 'extends = "base"\nseed = 2\n')
    with pytest.raises(sc.ScenarioError) as exc:
        sc.load(child)
    assert exc.value.source == str(base) and exc.value.key == "origin.lat"
    grandchild = write(tmp_path, "g", 'extends = "child"\n[origin]\nlat = 46.0\nlon = "x"\n')
    with pytest.raises(sc.ScenarioError) as exc:
        sc.load(grandchild)
    assert exc.value.source == str(grandchild) and exc.value.key == "origin.lon"


def test_extends_cycle_and_missing_parent(tmp_path):
    write(tmp_path, "a", 'extends = "b"\n')
    b = write(tmp_path, "b", 'extends = "a"\n')
    with pytest.raises(sc.ScenarioError, match="circular extends"):
        sc.load(b)
    c = write(tmp_path, "c", 'extends = "nowhere"\n')
    with pytest.raises(sc.ScenarioError) as exc:
        sc.load(c)
    assert exc.value.key == "extends"


def test_ue_path_interpolation(tmp_path):
    walk = "path = [[10.0, 0, 0, 1], [20.0, 10, -10, 1]]"
    p = write(tmp_path, "walk", MINIMAL.replace("position = [-3.0, 4.0]", walk))
    ue = sc.load(p).ue("B")
    assert ue.position_at(0.0) == (0.0, 0.0, 1.0)
    assert ue.position_at(15.0) == pytest.approx((5.0, -5.0, 1.0))
    assert ue.position_at(99.0) == (10.0, -10.0, 1.0)
    assert not ue.is_static


def test_mission_given_explicitly_is_kept(tmp_path):
    text = MINIMAL + '[[mission.ue]]\nid = "A"\nsrs = { n_cs = 0 }\n'
    s = sc.load(write(tmp_path, "m", text))
    assert [u["id"] for u in s.mission_dict()["ue"]] == ["A"]


@pytest.mark.parametrize("name", sc.available())
def test_completed_mission_round_trips_through_toml(name, tmp_path):
    import tomllib

    m = sc.load(name).mission_dict()
    text = sc.dump_toml(m)
    assert tomllib.loads(text) == m
    try:
        from onboard.mission_config import load_mission
    except ImportError:
        return
    p = tmp_path / "mission.toml"
    p.write_text(text)
    cfg = load_mission(p)
    assert cfg.ue_ids == [u.id for u in sc.load(name).ues]
