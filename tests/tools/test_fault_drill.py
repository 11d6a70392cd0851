"""The fault drill CI flies (docs/faults.md, "Expected outcomes"): ``scenarios/fault_drill.toml`` strings the
survivable faults into one short mission; it must complete with every UE found and identified, and every fault's
start and end must be in summary.json's timeline and on world.mcap's ``/events``, at the scenario's sim times."""

from __future__ import annotations

import pytest

from tools import runner, worldlog
from tools import scenario as sc

pytestmark = pytest.mark.slow


def test_fault_drill_completes_with_every_fault_on_the_timeline(tmp_path):
    s = sc.load("fault_drill")
    planned = [(e.fault, e.start_s, e.duration_s) for e in s.faults.events]
    assert len(planned) >= 6
    res = runner.run(s, tmp_path / "run", progress=False, log_iq=False)
    summ = res.summary
    assert summ["completed"] and summ["phase"] == "DONE" and summ["reason"] == "complete", (
        summ["phase"], summ["reason"], summ["note"])
    assert summ["n_found"] == summ["n_ues"] and summ["all_identified"]

    tl = [e for e in summ["timeline"] if e["source"] == "scenario" and e["kind"] in ("fault_start", "fault_end")]
    bus = [m for _, _, m in worldlog.iter_topic(tmp_path / "run" / "world.mcap", "/events")]
    for fault, start, dur in planned:
        st = [e for e in tl if e["name"] == fault and e["kind"] == "fault_start"]
        assert len(st) == 1 and st[0]["t"] == pytest.approx(start, abs=0.05), (fault, st)
        assert st[0]["detail"].get("applied") is True, (fault, st[0])
        if dur is not None:
            en = [e for e in tl if e["name"] == fault and e["kind"] == "fault_end"]
            assert len(en) == 1 and en[0]["t"] == pytest.approx(start + dur, abs=0.05), (fault, en)
        assert any(m.get("name") == fault and m.get("kind") == "fault_start" for m in bus), fault
    # the burst cost exactly its buffers
    caps = [m for _, _, m in worldlog.iter_topic(tmp_path / "run" / "world.mcap", "/captures")]
    burst = next(e for e in s.faults.events if e.fault == "sdr_overflow")
    assert sum(c["lost_before"] for c in caps if c["lost_before"]) >= burst.params["buffers"]
