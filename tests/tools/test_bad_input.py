"""Issue #16, parts 2 and 4: every bad input a clear error (file, key, reason, no traceback), exit codes of
``hil run`` that say whether the mission found every UE.

Each test below failed before the change: a non-UTF-8 file gave a bare ``UnicodeDecodeError``; an SRS wider than
the carrier, a UE kilometres outside the area and a 2^24-sample buffer passed validation; a mission that found no
UE exited 0.
"""

from __future__ import annotations

import json
import math

import pytest

from onboard.mission_config import MAX_BUFFER_SIZE, MissionConfig, MissionConfigError, load_mission
from onboard.nr import SrsConfig
from tools import runner
from tools import scenario as sc
from tools.scenario_checks import distance_outside


def _scenario(tmp_path, body: str, name: str = "bad.toml"):
    p = tmp_path / name
    p.write_text('extends = "ci_smoke"\n' + body)
    return p


# --------------------------------------------------------------------------------------------- non-UTF-8 files
def test_non_utf8_scenario_names_file_key_and_line(tmp_path, capsys):
    p = tmp_path / "latin1.toml"
    p.write_bytes('extends = "ci_smoke"\ndescription = "Feld bei K\xf6ln"\n'.encode("latin-1"))
    with pytest.raises(sc.ScenarioError) as exc:
        sc.load(p)
    e = exc.value
    assert e.source == str(p) and e.key == "description"
    assert "not UTF-8" in e.reason and "byte 0xf6 at line 2, column 26" in e.reason
    assert runner.main([str(p), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"{p}: description: not UTF-8" in err and "Traceback" not in err


def test_non_utf8_parent_scenario_is_named(tmp_path):
    parent = tmp_path / "parent.toml"
    parent.write_bytes(sc.SCENARIO_DIR.joinpath("ci_smoke.toml").read_bytes() + b"# caf\xe9\n")
    child = tmp_path / "child.toml"
    child.write_text('extends = "parent.toml"\n')
    with pytest.raises(sc.ScenarioError) as exc:
        sc.load(child)
    assert exc.value.source == str(parent) and "not UTF-8" in exc.value.reason and "line" in exc.value.reason


def test_non_utf8_mission_is_a_mission_error_and_onboard_fly_exits_2(tmp_path, capsys):
    from onboard import cli

    m = tmp_path / "mission.toml"
    text = sc.dump_toml(sc.load("ci_smoke").mission_dict()).replace('name = "ci_smoke"', 'name = "Wiese-\xe4"')
    m.write_bytes(text.encode("latin-1"))
    with pytest.raises(MissionConfigError) as exc:
        load_mission(m)
    assert str(exc.value).startswith(f"{m}: name: not UTF-8 text")
    assert cli.main(["fly", "--sdr", "ip:127.0.0.1:9", "--mavlink", "udp:127.0.0.1:9", "--mission", str(m)]) == 2
    err = capsys.readouterr().err
    assert f"{m}: name: not UTF-8" in err and "Traceback" not in err


# --------------------------------------------------------------------------------------- SRS wider than the carrier
def test_srs_wider_than_the_carrier_is_refused_by_scenario_and_mission(tmp_path):
    p = _scenario(tmp_path, '[[ue]]\nid = "UE1"\nposition = [0.0, 0.0, 1.0]\n'
                  'srs = { c_srs = 63, b_srs = 3, n_rrc = 0, n_cs = 0 }\n')
    with pytest.raises(sc.ScenarioError) as exc:
        sc.load(p)
    e = exc.value
    assert e.source == str(p) and e.key == "ue[0].srs"
    assert "m_SRS,0 = 272 RBs" in e.reason and "gnb.n_rb = 10" in e.reason and "6.4.1.4.3-1" in e.reason
    m = sc.load("ci_smoke").mission_dict()
    m["ue"][1]["srs"].update(c_srs=63, b_srs=3)
    with pytest.raises(MissionConfigError, match=r"^m\.toml: ue\[1\]\.srs: the SRS is wider than the carrier"):
        MissionConfig.from_dict(m, source="m.toml")


def test_srs_grid_overflow_boundaries():
    """C_SRS = 1 is 8 RBs (Table 6.4.1.4.3-1): from n_shift = 1 it reaches RB 8 of 10 (fits); from n_shift = 3
    its last subcarrier is 12·3 + 1 + 8·12 − 2 = 131 > 119 (does not); C_SRS = 2 (12 RBs) never fits 10 RBs."""
    assert SrsConfig(c_srs=1, b_srs=1, n_shift=1, k_tc_bar=1).grid_overflow(10) is None
    assert SrsConfig(c_srs=1, b_srs=1, n_shift=2).grid_overflow(10) is None
    assert "subcarrier 131" in SrsConfig(c_srs=1, b_srs=1, n_shift=3, k_tc_bar=1).grid_overflow(10)
    assert SrsConfig(c_srs=2, b_srs=0, n_shift=0).grid_overflow(10) is not None
    assert SrsConfig(c_srs=2, b_srs=0, n_shift=0).grid_overflow(12) is None


# --------------------------------------------------------------------------------------------- UEs outside the area
def test_ue_kilometres_outside_the_area_is_an_error_unless_warned(tmp_path):
    far = '[[ue]]\nid = "UE1"\nposition = [7000.0, 0.0, 1.0]\nsrs = { n_rrc = 0, n_cs = 0 }\n'
    p = _scenario(tmp_path, far)
    with pytest.raises(sc.ScenarioError) as exc:
        sc.load(p)
    e = exc.value
    assert e.source == str(p) and e.key == "ue[0].position"
    assert "6970 m outside" in e.reason and "checks.area_margin_m = 50 m" in e.reason  # the area spans ±30 m east
    s = sc.load(_scenario(tmp_path, far + '[checks]\nue_outside_area = "warn"\n', "warned.toml"))
    assert len(s.warnings) == 1 and "'UE1' is 6970 m outside" in s.warnings[0]
    # within the default margin it is fine; a tighter margin refuses it
    near = '[[ue]]\nid = "UE1"\nposition = [50.0, 0.0, 1.0]\nsrs = { n_rrc = 0, n_cs = 0 }\n'
    assert sc.load(_scenario(tmp_path, near, "near.toml")).warnings == ()
    with pytest.raises(sc.ScenarioError, match=r"ue\[0\]\.position: UE 'UE1' is 20 m outside"):
        sc.load(_scenario(tmp_path, near + "[checks]\narea_margin_m = 10.0\n", "tight.toml"))
    with pytest.raises(sc.ScenarioError, match=r"checks\.ue_outside_area: must be one of"):
        sc.load(_scenario(tmp_path, '[checks]\nue_outside_area = "ignore"\n', "mode.toml"))


def test_moving_ue_is_checked_along_its_path(tmp_path):
    body = ('[[ue]]\nid = "UE1"\npath = [[0.0, 0.0, 0.0, 1.0], [600.0, 0.0, 900.0, 1.0]]\n'
            'srs = { n_rrc = 0, n_cs = 0 }\n')
    with pytest.raises(sc.ScenarioError, match=r"ue\[0\]\.path: UE 'UE1' is 880 m outside"):
        sc.load(_scenario(tmp_path, body))


def test_distance_outside_a_polygon():
    square = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
    assert distance_outside((0.0, 0.0), square) == 0.0
    assert distance_outside((4.0, 0.0), square) == pytest.approx(3.0)
    assert distance_outside((4.0, 5.0), square) == pytest.approx(5.0)


# ------------------------------------------------------------------------------------------------- memory bounds
def test_buffer_beyond_the_memory_bound_is_refused_naming_it(tmp_path):
    m = sc.load("ci_smoke").mission_dict()
    m["radio"]["buffer_size"] = 1 << 24
    with pytest.raises(MissionConfigError) as exc:
        MissionConfig.from_dict(m, source="m.toml")
    msg = str(exc.value)
    assert msg.startswith("m.toml: radio.buffer_size: must be <= ") and "256 MiB of I/Q per capture" in msg
    m["radio"]["buffer_size"] = MAX_BUFFER_SIZE
    assert MissionConfig.from_dict(m, source="m.toml").radio.buffer_size == MAX_BUFFER_SIZE
    assert MAX_BUFFER_SIZE / 3.84e6 > 0.9  # close to a second of capture is still allowed
    p = _scenario(tmp_path, '[radio]\ncapture_interval_s = "continuous"\n[mission.radio]\nbuffer_size = 16777216\n')
    with pytest.raises(sc.ScenarioError, match="radio.buffer_size: must be <="):
        sc.load(p)


# ---------------------------------------------------------------------------------------------------- exit codes
def _summary(**kw):
    base = {"completed": True, "phase": "DONE", "n_found": 2, "n_ues": 2, "all_identified": True}
    return {**base, **kw}


def test_outcome_and_exit_code_per_case():
    cases = [
        (_summary(), False, "completed", 0),
        (_summary(n_found=0, all_identified=False), False, "partial", 3),
        (_summary(all_identified=False), False, "partial", 3),
        (_summary(completed=False, phase="ABORTED"), False, "aborted", 4),
        (_summary(completed=False, phase="REFINE"), False, "aborted", 4),  # the time limit
        (_summary(completed=False, phase="INIT"), True, "error", 1),
        (_summary(completed=False, interrupted="SIGTERM"), False, "interrupted", 143),
    ]
    for s, failed, want, code in cases:
        s["outcome"] = runner.outcome(s, onboard_failed=failed)
        assert (s["outcome"], runner.exit_code(s)) == (want, code), s
    assert not runner.logged_result_ok({"phase": "INIT", "reason": "no /result in flight.mcap (onboard stopped)"})
    assert not runner.logged_result_ok({}) and runner.logged_result_ok({"phase": "DONE", "reason": "complete"})


#: ci_smoke shrunk to a 12 m x 10 m area at 8 m, with a 40 dBm narrowband emitter beside UE1 (issue #16): the
#: receiver finds neither UE, the mission ends landed (DONE), and a third UE 300 m away is flown with a warning.
JAMMED = """
name = "jammed"
time_limit_s = 200.0
[uav]
home = [-6.0, -5.0, 0.0]
[[ue]]
id = "UE1"
position = [-3.0, 2.0, 1.0]
srs = { n_rrc = 0, n_cs = 0 }
[[ue]]
id = "UE2"
position = [3.0, -2.0, 1.0]
srs = { n_rrc = 1, n_cs = 3 }
[[interferer]]
position = [-2.0, 2.0, 1.0]
power_dbm = 40.0
[checks]
ue_outside_area = "warn"
[mission]
name = "jammed"
area = { extent_m = [12.0, 10.0] }
flight = { altitude_m = 8.0, speed_m_s = 6.0 }
refine = { radius_m = 3.0 }
"""


@pytest.mark.slow
def test_hil_run_exits_3_when_the_mission_lands_without_its_ues(tmp_path, capsys):
    p = _scenario(tmp_path, JAMMED + '[[ue]]\nid = "UE3"\nposition = [300.0, 0.0, 1.0]\n'
                  'srs = { n_rrc = 0, n_cs = 5 }\n', "jammed.toml")
    out = tmp_path / "run"
    rc = runner.main([str(p), "--out", str(out), "--quiet", "--no-iq", "--json"])
    captured = capsys.readouterr()
    printed = json.loads(captured.out)
    assert printed["phase"] == "DONE" and printed["completed"], printed["note"]
    assert printed["n_found"] < printed["n_ues"] == 3
    assert rc == 3 and printed["outcome"] == "partial"
    assert json.loads((out / "summary.json").read_text())["outcome"] == "partial"
    assert "hil run: warning: " in captured.err and "'UE3' is 294 m outside" in captured.err
    assert f"hil run: partial (exit 3): phase DONE, {printed['n_found']}/3 UEs found" in captured.err
    assert math.isfinite(printed["mission_time_s"])
