"""`hil bench --profile` and `hil bench ratio`."""

from __future__ import annotations

import json
import pstats

import pytest

from tools import bench


def _json_lines(out: str) -> list[dict]:
    return [json.loads(line) for line in out.splitlines() if line.startswith("{")]


def test_profile_writes_the_stats_of_the_benchmark_and_prints_its_top(tmp_path, capsys):
    assert bench.main(["sitl", "--quick", "--profile", str(tmp_path / "prof")]) == 0
    cap = capsys.readouterr()
    (line,) = _json_lines(cap.out)
    assert line["bench"] == "sitl" and line["profile"] == str(tmp_path / "prof" / "bench-sitl.pstats")
    st = pstats.Stats(line["profile"])
    funcs = {(f.replace("\\", "/").rsplit("/", 1)[-1], name) for (f, _, name) in st.stats}
    # the flight simulation's own functions are in it: the autopilot's and the flight model's steps
    assert ("autopilot.py", "step") in funcs and ("flight_model.py", "step") in funcs, sorted(funcs)[:20]
    assert "by own time" in cap.err and "tottime" in cap.err


@pytest.mark.slow
def test_ratio_is_the_mission_rate_over_the_flight_model_rate(capsys):
    assert bench.main(["ratio", "--quick"]) == 0
    (r,) = _json_lines(capsys.readouterr().out)
    assert r["bench"] == "ratio" and r["quick"] is True
    assert r["ratio"] == pytest.approx(r["mission_realtime_factor"] / r["sitl_realtime_factor"], rel=1e-2)
    assert r["cpu_ratio"] == pytest.approx(r["mission_cpu_realtime_factor"] / r["sitl_cpu_realtime_factor"], rel=1e-2)
    assert 0 < r["ratio"] < 1  # the whole mission costs more than its flight model alone


def test_unknown_benchmark_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        bench.main(["nope"])
    assert exc.value.code == 2 and "unknown benchmark 'nope'" in capsys.readouterr().err


def test_dsp_continuous_runs_the_receiver_on_one_core_and_restores_the_affinity(capsys):
    import os

    before = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    assert bench.main(["dsp", "--continuous", "--quick"]) == 0
    (r,) = _json_lines(capsys.readouterr().out)
    assert r["bench"] == "dsp" and r["continuous"] is True and r["buffer_samples"] == 38400
    assert r["realtime_factor"] > 0 and r["cpu_realtime_factor"] > 0
    # 6 UEs × 2 antennas × 2000 occasions/s: every occasion measured once locked (acquisition costs a few)
    assert 0.9 * 24000 <= r["measurements_per_stream_s"] <= 24000
    assert r["one_core"]["threads"] == 1
    if before is not None:
        assert r["one_core"]["cpu"] in before and os.sched_getaffinity(0) == before


def test_continuous_is_refused_for_other_benchmarks(capsys):
    with pytest.raises(SystemExit) as exc:
        bench.main(["sitl", "--continuous"])
    assert exc.value.code == 2 and "--continuous applies to the dsp benchmark" in capsys.readouterr().err
