"""`hil demo` and `hil bench dsp` run end to end on their synthetic scenes."""

from __future__ import annotations

import json

from tools import bench_dsp, cli, demo


def test_demo_finds_all_six(capsys):
    assert demo.main(["--slots", "60", "--seed", "3"]) == 0
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines() if line.startswith("ue")]
    assert [r[0] for r in rows] == [f"ue{i}" for i in range(1, 7)]
    for r in rows:
        assert r[2] == r[3]  # η̂ equals the configured n_cs
        found, total = (int(x) for x in r[4].split("/"))
        assert found >= total - 2


def test_demo_via_hil_cli(capsys):
    assert cli.main(["demo", "--slots", "20"]) == 0
    assert "acquisitions" in capsys.readouterr().out


def test_bench_dsp_quick_reports_a_rate(capsys):
    result = bench_dsp.run(quick=True)
    assert result["realtime_factor"] > 0 and result["occasions_detected"] > 0.99
    assert result["buffer_samples"] == 65536 and result["ues"] == 6
    json.dumps(result)
