"""hil figure cdf on a tiny flight: ci_smoke cut to 60 s of sim time (both UEs found, estimates made), the
baselines flown along it from world.mcap, the four methods' CDFs; one error recomputed from the logs."""

from __future__ import annotations

import json
import math

import pytest

from tools import figure_cdf, runner
from tools import scenario as sc

CUT = 'extends = "ci_smoke"\nname = "ci_smoke_cut"\ntime_limit_s = 60.0\n'


@pytest.fixture(scope="module")
def figure(tmp_path_factory):
    base = tmp_path_factory.mktemp("cdf")
    (base / "cut.toml").write_text(CUT)
    run_dir = base / "run"
    runner.run(sc.load(str(base / "cut.toml")), run_dir, progress=False, log_iq=False)
    out = base / "fig"
    assert figure_cdf.main(["rural", "--runs", str(run_dir), "--out", str(out)]) == 0
    return {"run": run_dir, "result": json.loads((out / "cdf-rural.json").read_text()), "png": out / "cdf-rural.png"}


@pytest.mark.slow
def test_cdf_json_has_all_four_methods_with_monotone_cdfs_ending_at_one(figure):
    r = figure["result"]
    assert figure["png"].stat().st_size > 0
    assert set(r["methods"]) == set(figure_cdf.METHODS) and r["flights"] == 1 and r["ues_per_flight"] == 2
    for m, s in r["methods"].items():
        assert s["n"] == 2, m
        xs, ps = [x for x, _ in s["cdf"]], [p for _, p in s["cdf"]]
        assert xs == sorted(xs) and ps == sorted(ps) and all(0 < p <= 1 for p in ps), m
        assert ps[-1] == 1.0
        assert s["ale_m"] == pytest.approx(sum(xs) / len(xs))


@pytest.mark.slow
def test_proposed_error_is_the_distance_from_the_summary_estimate_to_the_true_ue(figure):
    summary = json.loads((figure["run"] / "summary.json").read_text())
    flown = sc.load(str(figure["run"] / "scenario.toml"))
    ue = next(u for u in flown.ues if u.id == "UE1")
    est = next(u for u in summary["ues"] if u["id"] == "UE1")["estimates"]["mean_shift"]
    e, n, _ = ue.position_at(0.0)  # a static UE
    want = math.hypot(est["east"] - e, est["north"] - n)
    assert figure["result"]["runs"][0]["ues"]["UE1"]["proposed"] == pytest.approx(want, abs=1e-9)
    base = figure["result"]["runs"][0]["ues"]["UE1"]
    assert base["aoa"] >= 0 and base["tdoa"] >= 0
