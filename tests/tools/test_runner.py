"""hil run: the ci_smoke mission end to end (SITL + RF emulator + onboard), determinism, replay, report.

One lockstep flight of ``ci_smoke`` in-process, then the same scenario again in-process and with onboard as its own
process (``onboard fly`` against the iiod server and the SITL's TCP port): the three runs must write the same
message payloads in world.mcap and flight.mcap and the same summary but for wall time. The flight's own log must
replay through ``hil replay`` without a single divergence.
"""

from __future__ import annotations

import json
import shutil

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
