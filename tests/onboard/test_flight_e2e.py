"""End to end: the onboard mission flown by the harness against the SITL (JSBSim F450 + ArduCopter-like
autopilot over MAVLink) and the RF emulator's virtual Pluto, with the real SRS receiver."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.flight import FlightResult
from onboard.log import iter_topic

runner = pytest.importorskip("tools.runner")
scenario_mod = pytest.importorskip("tools.scenario")


@pytest.mark.slow
def test_ci_smoke_mission_flies_to_the_end(tmp_path):
    sc = scenario_mod.load("ci_smoke")
    run = runner.run(sc, tmp_path, progress=False, log_iq=False)
    res = FlightResult.from_dict(run.flight_result)
    assert res.phase == "DONE" and res.reason == "complete"
    assert res.mission_time_s is not None and 60 < res.mission_time_s < sc.time_limit_s
    assert all(e.found and e.n_measurements > 50 for e in res.estimates.values())
    assert res.measurements_untagged == 0
    # flight.mcap carries the same result and the mission's phases
    (_, logged), = list(iter_topic(tmp_path / "flight.mcap", "/result"))
    assert logged["phase"] == "DONE" and set(logged["estimates"]) == set(res.estimates)
    phases = [m["phase"] for _, m in iter_topic(tmp_path / "flight.mcap", "/mission/state")]
    for p in ("TAKEOFF", "CENTRE", "PERIMETER", "REFINE", "RTL", "DONE"):
        assert p in phases


@pytest.mark.slow
def test_helifly_six_ues_all_found(tmp_path):
    """The paper's field scene (§VI): six UEs in two subbands, three in a car — every one found, identified and
    localised by the estimator that steers the mission (the path-loss fit) within regression bounds of this one
    seed: 4 m outdoors, 12 m in the car. The harness issue's targets (≤ 2.5 m and ≤ 10 m, the paper measured
    1.8 m and 8.2 m after refinement) are means over seeds, measured with ``hil sweep``: one seed sits within
    0.1 m of 2.5 m outdoors, where a −126 dB change of the samples moves it across."""
    sc = scenario_mod.load("helifly_6ue")
    run = runner.run(sc, tmp_path, progress=False, log_iq=False)
    res = FlightResult.from_dict(run.flight_result)
    assert res.phase == "DONE" and res.missing == []
    assert len(res.estimates) == 6
    for e in res.estimates.values():
        assert e.found and e.n_measurements > 500 and e.mean_shift is not None and e.path_loss is not None
        assert np.all(np.isfinite(e.cov))
    assert res.mission_time_s <= 10.1 * 60  # the paper's longest flight
    assert run.summary["n_found"] == 6
    assert all(u["identified"] for u in run.summary["ues"])
    errors = run.summary["mean_error_m"]["path_loss"]
    assert errors["outdoor"] <= 4.0 and errors["car"] <= 12.0, errors
