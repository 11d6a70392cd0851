"""mission.toml: defaults from the paper, area forms, and errors that name the key and the reason."""

from __future__ import annotations

import copy

import pytest

from onboard.mission_config import MissionConfig, MissionConfigError, load_mission
from tests.onboard.test_flight_peer import mission_dict

MISSION_TOML = """
name = "helifly"
[area]
centre = [45.5232, 9.0410]
polygon = [[45.5228, 9.0404], [45.5228, 9.0416], [45.5236, 9.0416], [45.5236, 9.0404]]
[flight]
speed_m_s = 4.0
[radio]
carrier_hz = 866e6
gain_db = [50, 48]
[[ue]]
id = "UE1"
srs = { c_srs = 1, b_srs = 1, n_rrc = 0, n_cs = 0 }
[[ue]]
id = 2
srs = { c_srs = 1, b_srs = 1, n_rrc = 1, n_cs = 3 }
"""


def test_defaults_follow_the_paper(tmp_path):
    p = tmp_path / "mission.toml"
    p.write_text(MISSION_TOML)
    m = load_mission(p)
    assert m.name == "helifly" and m.ue_ids == ["UE1", "2"]
    assert m.flight.altitude_m == 25.0 and m.flight.speed_m_s == 4.0
    assert m.detection.m_th == 0.6 and m.detection.gamma_th == 0.6 and m.detection.gamma_scale == "amplitude"
    # polygon of 0.0012° lon × 0.0008° lat: ~93.6 m × ~88.9 m; kernels default to half of each (§V-A)
    assert m.area.width_m == pytest.approx(93.6, abs=0.5) and m.area.height_m == pytest.approx(88.9, abs=0.5)
    assert m.localise.h_x_m == pytest.approx(m.area.width_m / 2) and m.localise.h_y_m == pytest.approx(
        m.area.height_m / 2
    )
    assert m.radio.gains_db == (50.0, 48.0) and m.radio.n_rb_grid == 10 and m.radio.sample_rate_hz == 3.84e6
    assert m.localise.steer == "mean_shift"
    # counter-clockwise polygon in east/north about the centre
    e, n = m.area.to_enu(45.5236, 9.0416)
    assert (e, n) == pytest.approx(m.area.polygon_enu[2], abs=1e-6)


def test_scenario_excerpt_with_a_mission_table(tmp_path):
    p = tmp_path / "m.toml"
    text = MISSION_TOML.replace('name = "helifly"', "")
    for a, b in (("[area]", "[mission.area]"), ("[flight]", "[mission.flight]"), ("[radio]", "[mission.radio]"),
                 ("[[ue]]", "[[mission.ue]]")):  # fmt: skip
        text = text.replace(a, b)
    p.write_text("[mission]\n" + text)
    assert load_mission(p).ue_ids == ["UE1", "2"]


def test_extent_and_polygon_m():
    m = MissionConfig.from_dict(mission_dict())
    assert m.area.polygon_enu == ((-50.0, -40.0), (50.0, -40.0), (50.0, 40.0), (-50.0, 40.0))
    d = mission_dict()
    d["area"] = {"centre": [45.0, 9.0], "polygon_m": [[0, 0], [0, 30], [40, 30], [40, 0]]}  # clockwise
    m = MissionConfig.from_dict(d)
    assert m.area.polygon_enu == ((40.0, 0.0), (40.0, 30.0), (0.0, 30.0), (0.0, 0.0))  # counter-clockwise now


@pytest.mark.parametrize(
    "edit,match",
    [
        (lambda d: d["area"].pop("centre"), r"area\.centre: required key is missing"),
        (lambda d: d["area"].update(centre=[95.0, 9.0]), r"area\.centre: latitude must be in"),
        (lambda d: d["area"].update(polygon_m=[[0, 0], [1, 1]]), r"area\.polygon: give exactly one of"),
        (lambda d: d["flight"].update(altitude_m=500), r"flight\.altitude_m: must be <= 120"),
        (lambda d: d["flight"].update(speed_m_s="fast"), r"flight\.speed_m_s: expected a number, got 'fast'"),
        (lambda d: d["flight"].update(altitud_m=20), r"flight\.altitud_m: unknown key"),
        (lambda d: d.update(ue=[]), r"ue: expected a non-empty array"),
        (lambda d: d["ue"][1].update(id="UE1"), r"ue\[1\]\.id: duplicate UE id 'UE1'"),
        (lambda d: d["ue"][0]["srs"].update(n_cs=9), r"ue\[0\]\.srs: .*n_cs"),
        (lambda d: d["ue"][0]["srs"].update(colour=1), r"ue\[0\]\.srs: .*colour"),
        (lambda d: d.setdefault("detection", {}).update(gamma_th=1.5), r"detection\.gamma_th: must be <= 1"),
        (lambda d: d.setdefault("detection", {}).update(m_th=0), r"detection\.m_th: must be > 0"),
        (lambda d: d["radio"].update(gain_db=90), r"radio\.gain_db: AD9361 receive gain must be in"),
        (lambda d: d["radio"].update(n_rb_grid=20), r"radio\.n_rb_grid: 20 RB .* exceeds the sample rate"),
        (lambda d: d.setdefault("localise", {}).update(steer="magic"), r"localise\.steer: must be one of"),
        (lambda d: d.setdefault("localise", {}).update(h_x_m=-1), r"localise\.h_x_m: must be > 0"),
        (lambda d: d.setdefault("refine", {}).update(until="forever"), r"refine\.until: must be one of 'laps', 'conv"),
        (lambda d: d.setdefault("refine", {}).update(converge_m=0), r"refine\.converge_m: must be > 0 \(re-centring"),
    ],
)
def test_errors_name_the_key_and_the_reason(edit, match):
    d = copy.deepcopy(mission_dict())
    edit(d)
    with pytest.raises(MissionConfigError, match=match) as e:
        MissionConfig.from_dict(d, source="m.toml")
    assert str(e.value).startswith("m.toml: ")


def test_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(MissionConfigError, match="cannot read"):
        load_mission(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("area = [\n")
    with pytest.raises(MissionConfigError, match="bad.toml: not valid TOML"):
        load_mission(bad)
