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
