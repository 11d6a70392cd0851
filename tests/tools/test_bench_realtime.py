"""hil bench realtime: the real-time clock's lateness figures, with two ground stations attached (a short run;
the figure itself is the benchmark's, at 120 s on a quiet machine, not asserted here)."""

from __future__ import annotations

import math

import pytest

from tools import bench_realtime


@pytest.mark.slow
def test_bench_realtime_measures_the_clock_with_two_ground_stations():
    r = bench_realtime.run(duration_s=6.0, onboard="inprocess")
    assert r["ground_stations"] == 2 and all(n > 50 for n in r["gcs_messages_received"]), r
    assert r["live_view"] is True  # the page's server side, as hil run has it in real time
    assert 5.0 <= r["sim_time_s"] <= 6.5, r  # paced to the wall clock at speed-up 1
    ap, cap = r["autopilot_lateness_ms"], r["capture_lateness_ms"]
    # the clock thread wakes once per due autopilot step or batch of them: hundreds of samples a second
    assert ap["n"] > 300 * r["sim_time_s"] * 0.5, ap
    assert cap["n"] >= 3, cap
    for s in (ap, cap):
        assert 0.0 <= s["p50"] <= s["p99"] <= s["max"] and math.isfinite(s["max"]), s
