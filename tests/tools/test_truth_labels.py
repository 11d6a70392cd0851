"""Truth labels and M[n0] of a flown mission (issue #15, item 3): world.mcap ``/srs_paths``, flight.mcap's
``metric``, ``truth_labels.jsonl`` and summary.json's ``identification_errors_by_truth_label``.

One short lockstep flight of ci_smoke with both UEs on one subband (cyclic shifts 0 and 4), so that each
measurement has two candidates; its labels are recomputed at one capture from an independently rebuilt scene
(``link_report``'s direct-path delays, not ``rf_emulator.srs_paths``).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from onboard.dsp.receiver import Measurement
from onboard.nr import slot_duration, symbol_layout
from rf_emulator.pose import UavPose
from tools import runner, worldlog
from tools import scenario as sc
from tools.linklevel import truth_labels
from tools.world import build_rf_scene, streams

SHARED = """extends = "ci_smoke"
name = "ci_smoke_shared"
time_limit_s = 34.0

[[ue]]
id = "UE1"
position = [-12.0, 8.0, 1.0]
srs = { n_rrc = 0, n_cs = 0 }
power_dbm = 0.0
placement = "outdoor"

[[ue]]
id = "UE2"
position = [14.0, -9.0, 1.0]
srs = { n_rrc = 0, n_cs = 4 }
power_dbm = 0.0
placement = "outdoor"
"""


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    base = tmp_path_factory.mktemp("labels")
    path = base / "ci_smoke_shared.toml"
    path.write_text(SHARED)
    scenario = sc.load(str(path))
    out = base / "run"
    result = runner.run(scenario, out, progress=False)
    rows, _ = runner._flight_rows(out / "flight.mcap")
    labels = [json.loads(line) for line in (out / "truth_labels.jsonl").read_text().splitlines()]
    return {"scenario": scenario, "out": out, "summary": result.summary, "rows": rows, "labels": labels}


@pytest.mark.slow
def test_every_measurement_has_m_n0_in_0_1_and_a_label_line(flight):
    rows, labels = flight["rows"], flight["labels"]
    assert len(rows) > 50
    assert all("metric" in r and 0.0 <= r["metric"] <= 1.0 for r in rows)
    assert len(labels) == len(rows)
    assert all(lab["t"] == r["t"] and lab["ue_id"] == r["ue_id"] for lab, r in zip(labels, rows))
    assert {lab["label"] for lab in labels} <= {"UE1", "UE2", None}


@pytest.mark.slow
def test_summary_reports_the_misidentification_rate_by_truth_label(flight):
    s, labels = flight["summary"], flight["labels"]
    by = s["identification_errors_by_truth_label"]
    bad = sum(1 for lab in labels if lab["label"] != lab["ue_id"])
    assert by["measurements"] == len(labels) and by["misidentified"] == bad
    assert by["rate"] == pytest.approx(bad / len(labels))
    assert by["rate"] < 0.05  # both UEs heard well above the noise: the receiver tells them apart
    per = {u["id"]: u["identification_errors_by_truth_label"] for u in s["ues"]}
    assert sum(p["measurements"] for p in per.values()) == len(labels)
    on_disk = json.loads((flight["out"] / "summary.json").read_text())
    assert on_disk["identification_errors_by_truth_label"] == by
    again = runner.resummarise(flight["out"], flight["scenario"])  # from the logs alone
    assert again["identification_errors_by_truth_label"] == by


@pytest.mark.slow
def test_recorded_arrivals_match_what_the_receiver_measured(flight):
    """The world's SRS arrivals against the receiver's own: window + ε̂ of each measurement lands on its UE's
    strongest path within 1.5 samples (the AD9361 filter's group delay, ~0.7 samples, included)."""
    out, rows = flight["out"], flight["rows"]
    paths = [m for _, _, m in worldlog.iter_topic(out / "world.mcap", "/srs_paths")]
    starts = np.array([p["t_start"] for p in paths])
    offsets = []
    for r in rows:
        i = int(np.argmin(np.abs(starts - (r["t"] - r["sample_index"] / 3.84e6))))
        ue = next(u for u in paths[i]["ues"] if u["ue_id"] == r["ue_id"])
        arr = np.asarray(ue["arrivals"]) + ue["paths"][r["antenna"]][0][0]
        offsets.append(r["sample_index"] + r["epsilon"] - arr[np.argmin(np.abs(arr - r["sample_index"]))])
    assert np.mean(np.abs(offsets) < 1.5) > 0.9, np.percentile(offsets, [5, 50, 95])


@pytest.mark.slow
def test_labels_agree_with_a_direct_recomputation_at_one_capture(flight):
    scenario, out, rows, labels = flight["scenario"], flight["out"], flight["rows"], flight["labels"]
    caps = [m for _, _, m in worldlog.iter_topic(out / "world.mcap", "/captures")]
    starts = np.array([c["t_start"] for c in caps])
    buf_t = np.array([r["t"] - r["sample_index"] / 3.84e6 for r in rows])
    cap_of = np.argmin(np.abs(starts[None, :] - buf_t[:, None]), axis=1)
    j = int(cap_of[len(rows) // 2])
    cap = caps[j]
    mine = [k for k in range(len(rows)) if cap_of[k] == j]
    assert len(mine) >= 2
    scene = build_rf_scene(scenario, streams(scenario)["scene"])  # the same seed: the same scene
    pose = UavPose(position_enu=np.array([cap["east"], cap["north"], cap["up"]]), velocity_enu=np.zeros(3))
    fs = 3.84e6
    t0, t_slot = cap["t_start"], slot_duration(1)
    starts_sym, cp = symbol_layout(128, 1, 0)
    useful = float(starts_sym[13] + cp[13])  # the SRS symbol (l_0 = 13) of every slot (periodicity 1)
    shifts = {u.id: int(u.srs.get("n_cs", 0)) for u in scenario.ues}
    k0 = math.floor(t0 / t_slot) - 1
    for k in mine:
        r = rows[k]
        arrivals = {}
        for lk in scene.link_report(t0, pose):
            if lk["antenna"] != r["antenna"]:
                continue
            ks = np.arange(k0, k0 + math.ceil(cap["duration_s"] / t_slot) + 3)
            arrivals[str(lk["ue_id"])] = (ks, (ks * t_slot + lk["delay_s"] - t0) * fs + useful)
        m = Measurement(r["t"], r["sample_index"], r["antenna"], r["subband"], r["ue_id"], r["eta"],
                        r["gamma_db"], r["epsilon"], r["snr_db"], r["metric"])
        want = truth_labels([m], arrivals, {u: u for u in arrivals}, shifts)[0]
        assert labels[k]["label"] == want, (k, r, want)


@pytest.mark.slow
def test_vectorised_labels_equal_linklevel_truth_labels_row_by_row(flight):
    """tools.truth_labels labels a whole flight at once; each row's label must be what tools.linklevel.truth_labels
    (the link-level figures' function) gives for that row alone, over the same capture's paths."""
    from types import SimpleNamespace

    from tools.truth_labels import subband_k0

    out, rows = flight["out"], flight["rows"]
    paths = [m for _, _, m in worldlog.iter_topic(out / "world.mcap", "/srs_paths")]
    k0s = subband_k0(flight["scenario"])
    starts = np.array([p["t_start"] for p in paths])
    for r, lab in zip(rows, flight["labels"]):
        t_buf = r["t"] - r["sample_index"] / paths[0]["sample_rate"]
        cap = paths[int(np.argmin(np.abs(starts - t_buf)))]
        arrivals, owner, shifts = {}, {}, {}
        for ue in cap["ues"]:
            if int(ue["k0"]) != k0s.get(int(r.get("subband", 0))):
                continue
            base = np.asarray(ue["arrivals"], float)
            for j, (excess, _) in enumerate(ue["paths"][int(r.get("antenna", 0))]):
                arrivals[f"{ue['ue_id']}/p{j}"] = (np.arange(base.size), base + float(excess))
                owner[f"{ue['ue_id']}/p{j}"] = ue["ue_id"]
            shifts[ue["ue_id"]] = int(ue["n_cs"])
        m = SimpleNamespace(sample_index=int(r["sample_index"]), eta=float(r["eta"]), epsilon=float(r["epsilon"]))
        want = truth_labels([m], arrivals, owner, shifts)[0] if arrivals else None
        assert lab["label"] == want, r
