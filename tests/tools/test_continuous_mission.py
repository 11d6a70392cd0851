"""A lockstep mission with ``[radio] capture_interval_s = "continuous"`` (issue #18): ci_smoke cut to 40 s of sim time.

Every rx() buffer must start where the previous one ended (the harness's captures back to back, none lost), the
onboard receiver must see one stream (no ``gap`` sync event after the first buffer) and track both UEs' SRS
occasions through it, and the flight must go on in lockstep (take-off and the survey reached within 40 s).
"""

from __future__ import annotations

import json

import pytest

from onboard.log import iter_topic
from tools import runner, worldlog
from tools import scenario as sc

SIM_S = 40.0

CONTINUOUS = f"""
extends = "ci_smoke"
name = "ci_smoke_continuous"
time_limit_s = {SIM_S}

[radio]
capture_interval_s = "continuous"
"""


@pytest.mark.slow
def test_continuous_capture_flies_in_lockstep_with_back_to_back_buffers(tmp_path):
    scenario = sc.loads(CONTINUOUS, source="ci_smoke_continuous.toml")
    assert scenario.radio.capture_interval_s == 0.0
    result = runner.run(scenario, tmp_path, progress=False, log_iq=False)
    s = result.summary
    print(json.dumps({k: s[k] for k in ("sim_time_s", "wall_time_s", "realtime_factor", "buffers", "phase")}))
    assert s["sim_time_s"] >= SIM_S - 0.05 and s["buffers_lost"] == 0
    phases = [e["name"] for e in s["timeline"] if e["kind"] == "phase"]
    assert "TAKEOFF" in phases and phases[-1] not in ("TAKEOFF", "ARM", "GUIDED", "WAIT_GNSS"), phases

    caps = [v for _, _, v in worldlog.iter_topic(tmp_path / "world.mcap", "/captures")]
    assert len(caps) == s["buffers"] and len(caps) >= 0.99 * SIM_S / caps[0]["duration_s"]
    fs = 3.84e6
    for prev, cur in zip(caps, caps[1:]):  # each capture starts where the previous ended (within a sample)
        assert cur["lost_before"] == 0
        assert abs(cur["t_start"] - (prev["t_start"] + prev["duration_s"])) < 1.0 / fs, (prev, cur)

    sync = [v for _, v in iter_topic(tmp_path / "flight.mcap", "/sync")]
    assert not [e for e in sync if e["kind"] == "gap"], "the receiver saw a discontinuous stream"
    assert sum(e["kind"] == "lost" for e in sync) <= 4
    rows = [m for _, rec in iter_topic(tmp_path / "flight.mcap", "/measurements") for m in rec["measurements"]]
    by_ue = {u: [m for m in rows if m["ue_id"] == u] for u in ("UE1", "UE2")}
    for u, ms in by_ue.items():  # both UEs tracked for most of the flight, at both antennas
        assert len(ms) > 500 * SIM_S, (u, len(ms))
        assert {m["antenna"] for m in ms} == {0, 1}
        assert max(m["t"] for m in ms) > SIM_S - 1.0
