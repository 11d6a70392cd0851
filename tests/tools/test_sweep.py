"""hil sweep: seed parsing and the aggregate over run summaries (the flights themselves are test_runner's)."""

from __future__ import annotations

import pytest

from tools import sweep


def test_parse_seeds():
    assert sweep.parse_seeds("1-3,7, 2") == [1, 2, 3, 7]
    assert sweep.parse_seeds("5") == [5]
    for bad in ("3-1", "x", "", "-2"):
        with pytest.raises(ValueError, match="--seeds"):
            sweep.parse_seeds(bad)


def _ue(placement, ms, pl, found=True, misid=0):
    est = {}
    if ms is not None:
        est["mean_shift"] = {"error_m": ms}
    if pl is not None:
        est["path_loss"] = {"error_m": pl}
    return {"placement": placement, "found": found, "identified": found and misid == 0,
            "identification_errors": misid, "estimates": est}


def test_aggregate_statistics_by_estimator_and_placement():
    runs = [
        {"mission_time_s": 300.0, "completed": True, "realtime_factor": 20.0,
         "ues": [_ue("outdoor", 1.0, 2.0), _ue("car", 9.0, None)]},
        {"mission_time_s": 500.0, "completed": False, "realtime_factor": 30.0,
         "ues": [_ue("outdoor", 3.0, 4.0), _ue("car", None, None, found=False, misid=2)]},
    ]
    agg = sweep.aggregate(runs)
    assert agg["mean_shift"]["all"] == {"mean_m": pytest.approx(13 / 3), "std_m": pytest.approx(3.399, abs=1e-3),
                                        "median_m": 3.0, "n": 3}
    assert agg["mean_shift"]["outdoor"]["mean_m"] == 2.0 and agg["mean_shift"]["car"]["n"] == 1
    assert agg["path_loss"]["car"] == {"n": 0}
    assert agg["found_fraction"] == 0.75 and agg["identified_fraction"] == 0.75
    assert agg["identification_errors"] == 2
    assert agg["mission_time_s"] == {"mean": 400.0, "max": 500.0} and agg["completed"] == 1
    assert agg["realtime_factor_mean"] == 25.0


def test_identification_errors_from_true_links():
    from tools import runner

    # UE A heard well at both captures; UE B inaudible at the second capture (SNR -20 dB)
    links = {"A": {0: [(0.0, 20.0, -60.0), (1.0, 20.0, -62.0)]},
             "B": {0: [(0.0, 15.0, -65.0), (1.0, -20.0, -100.0)]}}
    rows = [
        {"t": 0.001, "ue_id": "A", "antenna": 0, "gamma_db": 56.0},   # offset +116 dB: consistent
        {"t": 1.001, "ue_id": "A", "antenna": 0, "gamma_db": 54.5},
        {"t": 0.002, "ue_id": "B", "antenna": 0, "gamma_db": 51.0},
        {"t": 1.002, "ue_id": "B", "antenna": 0, "gamma_db": 30.0},   # B could not have been heard: misidentified
        {"t": 1.003, "ue_id": "A", "antenna": 0, "gamma_db": 54.0 + 25.0},  # 25 dB above what A can give
    ]
    assert runner.identification_errors(rows, links) == {"B": 1, "A": 1}
    assert runner.identification_errors(rows, links, by_cause=True) == {"B": {"inaudible": 1, "excess": 0},
                                                                        "A": {"inaudible": 0, "excess": 1}}


def test_identification_errors_match_a_row_to_the_capture_nearest_its_time():
    """Onboard stamps a buffer with the newest vehicle time it has, up to a telemetry period before the capture
    started (flight.py): a row stamped 70 ms before the capture at t = 1 s belongs to that capture, not to the
    one at t = 0."""
    from tools import runner

    links = {"A": {0: [(0.0, 20.0, -60.0), (1.0, 20.0, -60.0)]},
             "B": {0: [(0.0, 15.0, -65.0), (1.0, -20.0, -100.0)]}}
    rows = [{"t": 0.001, "ue_id": "A", "antenna": 0, "gamma_db": 56.0},
            {"t": 0.931, "ue_id": "A", "antenna": 0, "gamma_db": 56.0},
            {"t": 0.932, "ue_id": "B", "antenna": 0, "gamma_db": 51.0}]  # B was not heard at the 1 s capture
    assert runner.identification_errors(rows, links) == {"B": 1}


def test_sweep_flies_every_seed_and_writes_the_aggregate(tmp_path, capsys):
    """Two ci_smoke seeds as subprocesses (--jobs 2): a run directory each, sweep.json whose figures are the runs'
    own, the error CDF, and the closing lines naming both estimators, the oracle's budget and the mission time."""
    import json

    out = tmp_path / "sw"
    assert sweep.main(["ci_smoke", "--seeds", "1-2", "--out", str(out), "--jobs", "2"]) == 0
    runs = [json.loads((out / f"seed{s}" / "summary.json").read_text()) for s in (1, 2)]
    assert [r["seed"] for r in runs] == [1, 2] and all(r["completed"] for r in runs)
    agg = json.loads((out / "sweep.json").read_text())
    assert agg["seeds"] == [1, 2] and agg["completed"] == 2
    errs = [u["estimates"]["path_loss"]["error_m"] for r in runs for u in r["ues"]]
    assert agg["path_loss"]["all"]["mean_m"] == pytest.approx(sum(errs) / len(errs))
    assert agg["mission_time_s"]["max"] == max(r["mission_time_s"] for r in runs)
    assert (out / "error_cdf.png").stat().st_size > 10_000
    text = capsys.readouterr().out
    assert "seed 1: DONE" in text and "seed 2: DONE" in text
    assert "mean_shift: mean error" in text and "path_loss: mean error" in text
    assert "path loss only" in text and "+ fading" in text and "mission " in text
    assert sweep.main(["ci_smoke", "--seeds", "2-1"]) == 2  # a bad range is an error, nothing flown
