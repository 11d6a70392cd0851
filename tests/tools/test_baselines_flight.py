"""The AoA/TDoA baselines flown in the flight loop (issue #15 item 3; docs/baselines.md).

ci_smoke with ``[mission.baselines] methods = ["aoa", "tdoa"]``, lockstep, in-process (the narrowband buffers from
the virtual Pluto object, the array's windows over libiio from the run's iiod server) and with onboard as its own
process (both over libiio). Checked: every UE gets in-flight AoA and TDoA estimates (flight.mcap, /result,
summary.json); they agree with ``hil figure cdf``'s post-hoc computation on the same windows of the same run once
the one difference between the two — the pose source, the vehicle's telemetry in flight vs the world's truth after
it — is accounted for; both onboard modes write the same bytes; the narrowband chain is what it is without the
baselines; ``hil figure cdf --runs`` takes the in-flight estimates.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from onboard.log import iter_topic
from tools import figure_cdf, runner, worldlog
from tools import scenario as sc

BASELINES = 'extends = "ci_smoke"\nname = "ci_smoke_baselines"\n[mission.baselines]\nmethods = ["aoa", "tdoa"]\n'
#: in-flight minus post-hoc estimate vs the mean telemetry-minus-truth offset of the UAV over the windows used (m):
#: measured 0.02–0.08 m on ci_smoke seed 3 (offset −0.64, −0.13 m; estimates 0.1–1.4 m from the UEs)
POSE_SOURCE_TOLERANCE_M = 0.3


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    base = tmp_path_factory.mktemp("bl")
    (base / "bl.toml").write_text(BASELINES)
    scenario = sc.load(str(base / "bl.toml"))
    out = base / "run"
    result = runner.run(scenario, out, progress=False, log_iq=False)
    return {"base": base, "scenario": scenario, "out": out, "summary": result.summary}


@pytest.mark.slow
def test_every_ue_gets_in_flight_aoa_and_tdoa_estimates(flown):
    s, out = flown["summary"], flown["out"]
    assert s["completed"] and s["phase"] == "DONE", s["note"]
    est = [r for _, r in iter_topic(out / "flight.mcap", "/baselines/estimates")]
    assert len(est) == 1 and est[0]["final"] and est[0]["untagged"] == 0 and est[0]["used"] > 50
    rows = [r for _, r in iter_topic(out / "flight.mcap", "/baselines/measurements")]
    assert len(rows) == est[0]["used"]
    for r in rows:  # every window measured both UEs, with the element snapshot of each
        assert {m["ue_id"] for m in r["measurements"]} == {"UE1", "UE2"}
        assert all(len(m["snapshot"]) == 6 and m["snr_db"] > 10 for m in r["measurements"])
    result = next(r for _, r in iter_topic(out / "flight.mcap", "/result"))
    for u in s["ues"]:
        for m in ("aoa", "tdoa"):
            e = u["estimates"][m]
            assert e["windows"] == est[0]["used"] and e["error_m"] < 5.0, (u["id"], m, e)
            assert result["baselines"][u["id"]][m]["lat"] == e["lat"]
    assert set(s["mean_error_m"]) == {"mean_shift", "path_loss", "aoa", "tdoa"}


@pytest.mark.slow
def test_in_flight_estimates_match_the_post_hoc_ones_but_for_the_pose_source(flown):
    out = flown["out"]
    flight = {r["slot"]: r for _, r in iter_topic(out / "flight.mcap", "/baselines/measurements")}
    truth = {r["slot"]: r for _, _, r in worldlog.iter_topic(out / "world.mcap", "/baselines/windows")}
    assert set(flight) <= set(truth)
    offset = np.mean([[flight[k]["east"] - truth[k]["east"], flight[k]["north"] - truth[k]["north"]]
                      for k in flight], axis=0)  # fmt: skip  (mission ENU = scenario ENU in ci_smoke)
    assert flown["summary"]["mission_origin_enu"] == [0.0, 0.0, 0.0]
    post = figure_cdf.baselines_for_run(out, figure_cdf.parser().parse_args(["rural"]), slots=list(flight))
    for u in flown["summary"]["ues"]:
        assert post[u["id"]]["n"] == len(flight)
        for m in ("aoa", "tdoa"):
            e = u["estimates"][m]
            delta = np.array([e["east"], e["north"]]) - post[u["id"]]["position"][m]
            assert np.hypot(*(delta - offset)) < POSE_SOURCE_TOLERANCE_M, (u["id"], m, delta, offset)


@pytest.mark.slow
def test_subprocess_onboard_writes_the_same_logs_and_the_narrowband_is_untouched(flown, tmp_path):
    out = flown["out"]
    want = {n: worldlog.payload_digest(out / n) for n in ("world.mcap", "flight.mcap")}
    keep = out.parent / "inprocess"
    out.rename(keep)
    try:
        runner.run(flown["scenario"], out, progress=False, log_iq=False, onboard="subprocess")
        assert {n: worldlog.payload_digest(out / n) for n in ("world.mcap", "flight.mcap")} == want
    finally:
        import shutil

        shutil.rmtree(out, ignore_errors=True)
        keep.rename(out)
    plain = tmp_path / "plain"
    runner.run(sc.load("ci_smoke"), plain, progress=False, log_iq=False)
    for topic in ("/measurements", "/sync", "/estimates", "/mission/state"):
        a = [r for _, r in iter_topic(out / "flight.mcap", topic)]
        assert a and a == [r for _, r in iter_topic(plain / "flight.mcap", topic)], topic
    topics = {t for t, _, _ in worldlog.iter_topic(plain / "world.mcap")}
    assert "/baselines/windows" not in topics


@pytest.mark.slow
def test_figure_cdf_uses_the_in_flight_baselines(flown, tmp_path):
    assert figure_cdf.main(["rural", "--runs", str(flown["out"]), "--out", str(tmp_path)]) == 0
    r = json.loads((tmp_path / "cdf-rural.json").read_text())
    assert r["runs"][0]["baselines"] == "in-flight"
    for u in flown["summary"]["ues"]:
        for m in ("aoa", "tdoa"):
            assert r["runs"][0]["ues"][u["id"]][m] == u["estimates"][m]["error_m"]


def test_radio_array_keys_are_checked_and_name_the_file(tmp_path):
    p = tmp_path / "arr.toml"
    p.write_text('extends = "ci_smoke"\n[radio.array]\nphase_error_deg = 2.0\ngain_error_db = 0.1\n')
    a = sc.load(str(p)).radio.array
    assert (a.phase_error_deg, a.gain_error_db, a.power_offset_db) == (2.0, 0.1, 0.0)
    p.write_text('extends = "ci_smoke"\n[radio.array]\nphase_err_deg = 2.0\n')
    with pytest.raises(sc.ScenarioError, match=r"arr\.toml.*radio\.array\.phase_err_deg"):
        sc.load(str(p))
    p.write_text('extends = "ci_smoke"\n[radio.array]\ngain_error_db = -1\n')
    with pytest.raises(sc.ScenarioError, match=r"radio\.array\.gain_error_db: must be ≥ 0"):
        sc.load(str(p))
