"""`hil bench sitl` smoke test: it flies and reports a real-time factor (the figure itself is not asserted)."""

from tools import bench_sitl


def test_bench_sitl_quick_reports_a_flight():
    r = bench_sitl.run(quick=True)
    assert r["realtime_factor"] > 0 and r["sim_s"] == 20.0
    assert r["messages_out"] > 500 and r["bytes_out"] > 10_000
    assert abs(r["final_alt_m"] - 25.0) < 1.0 and r["final_north_m"] > 20.0
