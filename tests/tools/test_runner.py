"""hil run: the ci_smoke mission end to end (SITL + RF emulator + onboard), determinism, replay, report.

One lockstep flight of ``ci_smoke`` in-process, then the same scenario again in-process and with onboard as its own
process (``onboard fly`` against the iiod server and the SITL's TCP port): the three runs must write the same
message payloads in world.mcap and flight.mcap and the same summary but for wall time. The flight's own log must
replay through ``hil replay`` without a single divergence.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from tools import report, runner, worldlog
from tools import scenario as sc

#: Regression bounds of the ci_smoke flight (2 outdoor UEs in a 60 m x 40 m area). They are what the chain
#: achieves today with margin, not the paper's figures (those are targets measured with `hil run`, see the
#: README): a change that loses a UE, slows the mission or degrades localisation beyond them fails CI.
CI_MAX_ERROR_M = 40.0
CI_MAX_MISSION_S = 300.0


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    base = tmp_path_factory.mktemp("smoke")
    out = base / "run"
    result = runner.run(sc.load("ci_smoke"), out, progress=False)
    first = base / "first"
    shutil.copytree(out, first)
    return {"summary": result.summary, "first": first, "out": out}


@pytest.mark.slow
def test_ci_smoke_flies_the_whole_mission(smoke):
    s = smoke["summary"]
    print(json.dumps({k: s[k] for k in ("mission_time_s", "wall_time_s", "realtime_factor", "mean_error_m")}))
    assert s["completed"] and s["phase"] == "DONE", s["note"]
    assert s["n_found"] == s["n_ues"] == 2 and s["all_identified"]
    assert 60.0 < s["mission_time_s"] <= CI_MAX_MISSION_S
    for u in s["ues"]:
        assert u["measurements"] > 100
        assert u["estimates"]["mean_shift"]["error_m"] <= CI_MAX_ERROR_M, u
        assert sum(u["identification_errors_by_cause"].values()) == u["identification_errors"]
    b = s["oracle_budget_m"]
    assert set(b) == {"path_loss_only", "with_shadowing", "with_antennas", "with_antennas_and_fading"}
    assert all(0.0 <= v < CI_MAX_ERROR_M for v in b.values()), b
    first = smoke["first"]
    on_disk = json.loads((first / "summary.json").read_text())
    assert runner.comparable(on_disk) == runner.comparable(json.loads(json.dumps(s)))
    topics = {t for t, _, _ in worldlog.iter_topic(first / "world.mcap")}
    assert {"/uav/truth", "/uav/state", "/ue/truth", "/map", "/links", "/captures", "/mavlink/to_vehicle",
            "/mavlink/from_vehicle"} <= topics
    meta = worldlog.metadata(first / "world.mcap")["scenario"]
    assert meta["name"] == "ci_smoke" and meta["seed"] == "3"


@pytest.mark.slow
def test_lockstep_runs_are_deterministic_in_process_and_subprocess(smoke):
    first, out = smoke["first"], smoke["out"]
    want = {name: worldlog.payload_digest(first / name) for name in ("world.mcap", "flight.mcap")}
    base = runner.comparable(json.loads((first / "summary.json").read_text()))
    for mode in ("inprocess", "subprocess"):
        again = runner.run(sc.load("ci_smoke"), out, progress=False, onboard=mode)
        got = {name: worldlog.payload_digest(out / name) for name in ("world.mcap", "flight.mcap")}
        assert got == want, f"{mode}: logs differ from the first in-process run"
        s = runner.comparable(json.loads(json.dumps(again.summary)))
        assert {k: v for k, v in s.items() if k != "onboard"} == {k: v for k, v in base.items() if k != "onboard"}


@pytest.mark.slow
def test_fresh_flight_log_replays_without_divergence(smoke):
    from tools import replay

    rep = replay.replay(smoke["first"] / "flight.mcap")
    assert rep.ok, [str(d) for d in rep.divergences[:5]]
    assert rep.measurements_replayed == rep.measurements_recorded > 0
    # every measurement carries the UAV's attitude (ATTITUDE is asked for before take-off): the polarimetric fit
    # steering ci_smoke uses it, and the replayed estimates above matched the recorded ones
    from onboard.log import iter_topic

    rows = [m for _, rec in iter_topic(smoke["first"] / "flight.mcap", "/measurements") for m in rec["measurements"]]
    assert rows and all(m["roll"] is not None and abs(m["roll"]) < 0.5 and -3.15 < m["yaw"] <= 3.15 for m in rows)


@pytest.mark.slow
def test_report_draws_the_run_and_the_cdf(smoke, tmp_path):
    cdf = tmp_path / "cdf.png"
    assert report.main([str(smoke["first"]), "--out", str(cdf)]) == 0
    for png in (smoke["first"] / "report.png", cdf):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    errs = report.errors([report.load_run(smoke["first"])])
    assert len(errs["mean_shift"]) == 2


def test_cli_rejects_bad_scenarios(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('extends = "ci_smoke"\n[radio]\nnoise_figure_db = 99\n')
    assert runner.main([str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "radio.noise_figure_db" in err and "≤ 30" in err
    assert runner.main(["no_such_scenario"]) == 2
    assert not (tmp_path / "o").exists()


def test_oracle_error_budget_separates_flight_pattern_shadowing_and_antennas():
    """The oracle's budget on a synthetic flight: a grid centred on the UE (the flight pattern costs nothing),
    the mean path loss alone finds it; a shadowing ramp of 0.3 dB/m westward drags Alg. 2 west by metres; an
    antenna gain ramp of 0.6 dB/m northward, added on top, drags it north."""
    from onboard.mission_config import MissionConfig

    s = sc.load("rural_4ue")
    cfg = MissionConfig.from_dict(s.mission_dict(), source="test")
    ue = (5.0, -3.0, 1.5)
    caps, track = [], []
    t = 0.0
    home_up = s.uav.home[2]
    for x in range(-55, 56, 5):
        for y in range(-43, 38, 5):
            d = ((x - ue[0]) ** 2 + (y - ue[1]) ** 2 + (25.0 - ue[2]) ** 2) ** 0.5
            pl = 20 * np.log10(d) + 40.0
            sf = -0.3 * (x - ue[0])  # shadowing "gain" increasing east
            caps.append((t, float(x), float(y), home_up + 25.0))
            gain = 0.6 * (y - ue[1])
            track.append((t, 30.0, -pl + sf + gain + 0.5 * np.sin(7 * t), -pl + sf, pl, gain))
            t += 1.0
    links = {"UE1": {0: track}}
    o = runner._oracle(s, cfg, "UE1", links, caps, ue)
    b = o["budget_m"]
    assert b["path_loss_only"] < 1.0
    assert b["with_shadowing"] > 5.0 and o["east"] < ue[0]  # pulled toward the low-loss (west) side
    assert b["with_antennas"] > b["with_shadowing"] + 3.0 and o["north"] > ue[1] + 3.0  # and toward the gain
    assert b["with_antennas_and_fading"] == o["error_m"]
    assert runner.mean_budget([o, o]) == pytest.approx(b)
    # a log without the antenna gain: the budget lacks that step; the mean over runs keeps the common steps
    o5 = runner._oracle(s, cfg, "UE1", {"UE1": {0: [r[:5] for r in track]}}, caps, ue)
    assert set(o5["budget_m"]) == {"path_loss_only", "with_shadowing", "with_antennas_and_fading"}
    assert set(runner.mean_budget([o, o5])) == set(o5["budget_m"])
    line = runner.budget_line(b)
    assert line.index("path loss only") < line.index("+ shadowing") < line.index("+ antennas") < line.index("+ fading")
    old = {"UE1": {0: [r[:3] for r in track]}}  # tracks of an older world log: no budget, the oracle stays
    assert "budget_m" not in runner._oracle(s, cfg, "UE1", old, caps, ue)
