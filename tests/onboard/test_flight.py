"""Flight: the main loop's log (flight.mcap topics, /result = FlightResult), capture-time rule, GCS datagrams."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from onboard.flight import Flight, FlightResult
from onboard.gcs import GcsReceiver
from onboard.log import iter_iq, iter_topic, topics
from onboard.mission_config import MissionConfig
from tests.onboard.test_flight_peer import SIX_UES, LockstepSdr, ScriptedCopter, SyntheticReceiver, mission_dict

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    out = tmp_path_factory.mktemp("flight")
    copter = ScriptedCopter()
    sdr = LockstepSdr(copter, n=2048)
    rx = SyntheticReceiver(sdr, SIX_UES)
    d = mission_dict()
    d["radio"] = {"buffer_size": 2048, "log_iq": True}
    gcs = GcsReceiver("127.0.0.1:0")
    f = Flight(sdr, copter.url, MissionConfig.from_dict(d), gcs=f"127.0.0.1:{gcs.addr[1]}", log_path=out / "f.mcap",
               receiver=rx)  # fmt: skip
    datagrams = []
    captures = []
    while f.turn < 1500:
        alive = f.step()
        captures.append((f.vehicle.time_s, f._prev_capture_end))
        while (m := gcs.receive(timeout=0)) is not None:
            datagrams.append(m)
        if not alive:
            break
    res = f.run()  # already over: closes and returns the result
    while (m := gcs.receive(timeout=0.2)) is not None:
        datagrams.append(m)
    gcs.close()
    copter.close()
    return res, out / "f.mcap", datagrams, sdr, captures, rx


def test_result_is_logged_and_round_trips(flown):
    res, path, *_ = flown
    assert res.phase == "DONE" and len(res.found) == 6
    (_, logged), = list(iter_topic(path, "/result"))
    back = FlightResult.from_dict(logged)
    assert back.phase == res.phase and back.mission_time_s == res.mission_time_s
    for u, e in res.estimates.items():
        b = back.estimates[u]
        assert b.path_loss == pytest.approx(e.path_loss) and b.mean_shift_latlon == pytest.approx(e.mean_shift_latlon)
        assert np.allclose(b.cov, e.cov) and b.n_measurements == e.n_measurements


def sdr_rx_calls(flown):
    return flown[5].calls


def test_log_has_every_topic(flown):
    _, path, _, sdr, *_ = flown
    t = topics(path)
    assert t["/sync"] == sdr_rx_calls(flown)
    (_, ev), *_ = list(iter_topic(path, "/sync"))
    assert ev["kind"] == "acquired" and ev["metric"] is None  # NaN is logged as null
    for topic in ("/sdr/iq", "/mavlink/in", "/mavlink/out", "/uav/fix", "/measurements", "/estimates",
                  "/ue/estimate", "/mission/state", "/log", "/result"):  # fmt: skip
        assert t.get(topic, 0) > 0, topic
    assert t["/sdr/iq"] == sdr.calls and t["/sdr/iq"] > 100
    states = [m["phase"] for _, m in iter_topic(path, "/mission/state")]
    assert states[-1] == "DONE" and "REFINE" in states
    out_types = {m["mavpackettype"] for _, m in iter_topic(path, "/mavlink/out")}
    assert {"COMMAND_LONG", "SET_POSITION_TARGET_GLOBAL_INT", "HEARTBEAT"} <= out_types
    final = [m for _, m in iter_topic(path, "/estimates") if m.get("final")]
    assert len(final) == 1 and len(final[0]["ues"]) == 6


def test_capture_time_rule_and_position_tags(flown):
    _, path, _, sdr, *_ = flown
    iq = list(iter_iq(path))
    # capture time = newest vehicle time at the buffer's return − its duration: the copter's true capture start,
    # late by at most one telemetry period (10 Hz GLOBAL_POSITION_INT) — the documented rule's resolution
    true_starts = np.array([t0 for t0, _ in sdr.truth])
    assert "capture_time" not in iq[0].header  # the first buffer returned before any vehicle time
    logged = [(r.header["seq"], r.header["capture_time"]) for r in iq if "capture_time" in r.header]
    assert len(logged) > 100
    lag = np.array([true_starts[seq] - t for seq, t in logged])
    assert np.all(lag >= -1e-9) and np.all(lag <= 0.5 + 1e-6)  # before positions flow: 2 Hz SYSTEM_TIME
    assert np.all(lag[5:] <= 0.1 + 1e-6)
    assert iq[5].header["sample_rate"] == 3.84e6 and iq[5].header["n_samples"] == 2048
    # measurement positions: telemetry interpolated at the measurement's time; vs the true position at the true
    # capture: within speed × lag + the telemetry's quantisation
    true_at = {round(t, 6): sdr.truth[seq][1] for seq, t in logged}
    checked = 0
    for _, m in iter_topic(path, "/measurements"):
        p = true_at[round(m["capture_time"], 6)]
        for row in m["measurements"][:2]:
            assert np.hypot(row["east"] - p[0], row["north"] - p[1]) < 5.0 * 0.1 + 0.05
            assert abs(row["up"] - p[2]) < 2.5 * 0.1 + 0.05
            checked += 1
    assert checked > 100


def test_gcs_datagrams_during_the_flight(flown):
    res, _, datagrams, *_ = flown
    kinds = [d["type"] for d in datagrams]
    assert kinds.count("final") == 1 and kinds.count("status") > 100
    seqs = [d["seq"] for d in datagrams]
    assert seqs == sorted(seqs)
    final = next(d for d in datagrams if d["type"] == "final")
    assert {u["id"] for u in final["ues"] if u["found"]} == set(SIX_UES)
    phases = {d["phase"] for d in datagrams}
    assert {"PERIMETER", "REFINE"} <= phases
    assert all(d["v"] == 1 for d in datagrams)
    # per UE its γ map: cells of the area's grid, more of them as the UAV covers the area
    grid = final["gamma_grid"]
    assert 0 < grid["nx"] <= 32 and 0 < grid["ny"] <= 32
    for u in final["ues"]:
        cells = u["gamma_map"]
        assert cells and all(0 <= i < grid["nx"] and 0 <= j < grid["ny"] for i, j, _ in cells)
        early = next(len(x["gamma_map"]) for d in datagrams for x in d["ues"] if x["id"] == u["id"] and x["gamma_map"])
        assert len(cells) > early


def test_onboard_fly_rejects_a_bad_mission(tmp_path):
    p = tmp_path / "mission.toml"
    p.write_text('[area]\ncentre = [45.0, 9.0]\nextent_m = [100, 80]\n[flight]\naltitude_m = 400\n'
                 '[[ue]]\nid = "a"\nsrs = {}\n')
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-m", "onboard.cli", "fly", "--sdr", "ip:127.0.0.1:1", "--mavlink",
                        "udpin:127.0.0.1:0", "--mission", str(p)], capture_output=True, text=True, env=env, cwd=ROOT,
                       timeout=60)  # fmt: skip
    assert r.returncode == 2
    assert "flight.altitude_m: must be <= 120" in r.stderr and str(p) in r.stderr
