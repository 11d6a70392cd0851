"""hil figure misid-spread|misid-diameter|sync-diameter: truth labels, M[n0], seeding, chunking, the curves."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest
import scipy.fft

from onboard.dsp.channelise import build_subbands
from onboard.dsp.identify import assign_shifts, despread, matching_pursuit
from onboard.dsp.receiver import Measurement, SrsReceiver, UeSrs
from onboard.dsp.sync import snr_from_metric
from tools import figure_common as fc
from tools import linklevel as ll
from tools.cli import main as hil
from tools.synthetic_scene import SceneUe, build_scene


def _args(tmp_path, **kw) -> argparse.Namespace:
    base = dict(trials=4, chunk=2, out=tmp_path, seed=0, snr_db=20.0, noise="relative", jobs=1, engine="local",
                address=None, retries=0, quiet=True)
    base.update(kw)
    return argparse.Namespace(**base)


def test_wilson_interval_known_values():
    p, lo, hi = fc.wilson(5, 100)
    assert p == 0.05 and lo == pytest.approx(0.02154, abs=1e-4) and hi == pytest.approx(0.11175, abs=1e-4)
    p, lo, hi = fc.wilson(0, 1000)
    assert p == 0 and lo == 0 and hi == pytest.approx(0.003827, abs=1e-5)  # 1 % resolved at 1000
    assert math.isnan(fc.wilson(0, 0)[0])


def test_truth_label_follows_the_signal_not_the_reported_shift():
    # ue0 (n_cs 0) arriving 8 samples = one U_b = 8 shift spacing after the window looks exactly like ue7 (n_cs 7)
    arrivals = {"ue0": (np.array([0]), np.array([108.0])), "ue4": (np.array([0]), np.array([100.0]))}
    shifts = {f"ue{i}": i for i in range(8)}
    owner = {"ue0": "ue0", "ue4": "ue4"}
    said_ue7 = Measurement(0.0, 100, 0, 0, "ue7", 7, 30.0, 0.0, 20.0)
    said_ue4 = Measurement(0.0, 100, 0, 0, "ue4", 4, 30.0, 0.1, 20.0)
    far = Measurement(0.0, 300, 0, 0, "ue4", 4, 30.0, 0.0, 20.0)  # no UE's SRS near that window
    assert ll.truth_labels([said_ue7, said_ue4, far], arrivals, owner, shifts) == ["ue0", "ue4", None]


def test_receiver_reports_m_n0_and_a_shifted_ue_is_misidentified():
    """The real receiver on ue0 and ue4 one U_b = 8 shift spacing apart in time (8 samples, inside the 9-sample
    CP): whichever it synchronises on, the other is reported under its neighbour's shift, and the truth label
    names the UE that really sent it; Measurement.metric is the M[n0] its SNR came from."""
    cfgs = ll.srs_configs(8)
    ues = [SceneUe("ue4", cfgs[4][1], snr_db=25.0, delay=2.0), SceneUe("ue0", cfgs[0][1], snr_db=25.0, delay=10.0)]
    scene = build_scene(ues, 3, np.random.default_rng(3), n_antennas=1, n_rb_grid=ll.N_RB_GRID)
    rx = SrsReceiver([UeSrs(u, c) for u, c in cfgs], ll.SAMPLE_RATE, ll.N_RB_GRID)
    ms = rx.process([scene.samples[0]], 0.0)
    first = [m for m in ms if m.sample_index == min(x.sample_index for x in ms)]
    labels = dict(zip((m.ue_id for m in first), ll.truth_labels(first, scene.arrivals, {"ue0": "ue0", "ue4": "ue4"},
                                                                 {u: c.n_cs for u, c in cfgs})))  # fmt: skip
    assert labels in ({"ue0": "ue0", "ue5": "ue4"}, {"ue7": "ue0", "ue4": "ue4"})
    for m in first:
        assert 0.9 < m.metric <= 1.0
        assert m.snr_db == pytest.approx(10 * np.log10(snr_from_metric(m.metric)))


def test_link_config_rejects_bad_values():
    with pytest.raises(ValueError, match="u_b = 3"):
        ll.LinkConfig("spread", 3)
    with pytest.raises(ValueError, match="noise"):
        ll.LinkConfig("spread", 2, noise="loud")
    with pytest.raises(ValueError, match="geometry"):
        ll.LinkConfig("ring", 2)


def test_two_chunkings_and_two_engines_give_identical_trials(tmp_path):
    cfg = [ll.LinkConfig("diameter", 2)]
    pts = [{"diameter_m": 3000.0}]
    a = fc.run_curves(cfg, pts, _args(tmp_path / "a", trials=5, chunk=2))
    b = fc.run_curves(cfg, pts, _args(tmp_path / "b", trials=5, chunk=5, jobs=2))
    assert a == b and len(a[(0, 0)]) == 5
    assert len({json.dumps(t.to_dict()) for t in a[(0, 0)]}) > 1  # trials differ from one another
    c = fc.run_curves([ll.LinkConfig("diameter", 2, seed=1)], pts, _args(tmp_path / "c", trials=5, chunk=5))
    assert c != a


def _direct_ues(samples: np.ndarray, window: int, cfgs) -> set[str]:
    """UEs identified by a direct call of de-spreading and Matching Pursuit on the half symbol at ``window``."""
    sb = build_subbands(cfgs, ll.SAMPLE_RATE, ll.N_RB_GRID)[0]
    n = np.arange(ll.BIG_L)
    x = samples[window : window + ll.BIG_L] * np.exp(-2j * np.pi * sb.k0_baseband * n / 128)
    c = despread(scipy.fft.fft(x)[: sb.m_sc], sb.base, ll.BIG_L)[None, :]
    comp = matching_pursuit(c, ll.BIG_L, len(sb.shifts) + 1)
    slot, _ = assign_shifts(comp.freq, np.array([sb.shifts], float), sb.n_cs_max, ll.BIG_L)
    return {sb.ue_ids[s] for s in slot[0] if s >= 0}


@pytest.mark.slow
def test_misid_spread_command_and_a_point_recomputed_directly(tmp_path):
    argv = ["figure", "misid-spread", "--trials", "6", "--chunk", "3", "--u-b", "4", "--disparities", "3",
            "--spreads", "0.5,4", "--out", str(tmp_path), "--quiet"]
    assert hil(argv) == 0
    data = json.loads((tmp_path / "misid-spread.json").read_text())
    assert (tmp_path / "misid-spread.png").stat().st_size > 10_000
    assert data["paper"]["reference_line"] == 0.01 and "relative" in data["noise"]
    row = next(r for r in data["points"] if r["spread_us"] == 4.0)
    cfg = ll.LinkConfig("spread", 4)
    point = {"disparity_db": 3.0, "spread_us": 4.0}
    k = n = 0
    for t in range(6):  # the same seeded trials, outside the campaign engine, through a direct identification
        rng = ll.trial_rng(cfg, point, 1, t)
        drawn = ll.draw_spread(cfg, point, rng)
        scene = build_scene(drawn.paths, 3, rng.spawn(1)[0], n_antennas=1, n_rb_grid=ll.N_RB_GRID)
        trial = ll.run_trial(cfg, point, 1, t)
        if trial.acquired:
            rx = SrsReceiver([UeSrs(u, c) for u, c in ll.srs_configs(4)], ll.SAMPLE_RATE, ll.N_RB_GRID)
            ms = rx.process([scene.samples[0]], 0.0)
            w = min(m.sample_index for m in ms)
            assert _direct_ues(scene.samples[0], w, ll.srs_configs(4)) == {said for said, _ in trial.labels}
        k += trial.n_misid
        n += len(trial.labels)
    assert (row["n_misidentified"], row["n_measurements"]) == (k, n)
    assert row["p_misid"] == pytest.approx(k / n) and row["ci95"] == pytest.approx(list(fc.wilson(k, n)[1:]))


@pytest.mark.slow
def test_misid_and_sync_diameter_commands_share_trials_and_match_direct_runs(tmp_path, capsys):
    common = ["--trials", "3", "--chunk", "3", "--u-b", "1,4", "--diameters", "40000", "--out", str(tmp_path)]
    assert hil(["figure", "misid-diameter", "--noise", "both", *common, "--quiet"]) == 0
    assert hil(["figure", "sync-diameter", *common]) == 0  # default --noise both: every chunk already done
    assert "4 already done" in capsys.readouterr().out
    misid = json.loads((tmp_path / "misid-diameter.json").read_text())
    sync = json.loads((tmp_path / "sync-diameter.json").read_text())
    assert {(r["u_b"], r["noise"]) for r in sync["points"]} == {(1, "relative"), (4, "relative"), (1, "physical"),
                                                                (4, "physical")}  # fmt: skip
    assert set(sync["noise"]) == {"relative", "physical"} and sync["paper"]["claims"][0]["up_to_diameter_m"] == 4e4
    assert misid["paper"]["claims"][1]["u_b"] == 4
    cfg = ll.LinkConfig("diameter", 4, noise="physical")
    trials = [ll.run_trial(cfg, {"diameter_m": 40000.0}, 0, t) for t in range(3)]
    row = next(r for r in sync["points"] if r["u_b"] == 4 and r["noise"] == "physical")
    m = [t.m_n0 if t.acquired else t.m_peak for t in trials]
    assert row["m_n0_median"] == pytest.approx(float(np.median(m)))
    assert row["acquired"] == sum(t.acquired for t in trials)
    mrow = next(r for r in misid["points"] if r["u_b"] == 4 and r["noise"] == "physical")
    assert mrow["n_measurements"] == sum(len(t.labels) for t in trials)
    # 40 km with physical noise: the farthest 23 dBm UEs are below the noise; relative noise keeps M[n0] high
    rel = next(r for r in sync["points"] if r["u_b"] == 1 and r["noise"] == "relative")
    assert rel["m_n0_median"] > 0.6


def test_figure_dispatcher_and_bad_options(tmp_path, capsys):
    assert hil(["figure"]) == 0
    out = capsys.readouterr().out
    assert "misid-spread" in out and "sync-diameter" in out
    assert hil(["figure", "nope"]) == 2
    for argv, msg in ((["misid-diameter", "--u-b", "3"], "--u-b"), (["sync-diameter", "--trials", "0"], "--trials"),
                      (["misid-spread", "--noise", "physical"], "relative only"),
                      (["misid-diameter", "--diameters", "x"], "comma list")):  # fmt: skip
        with pytest.raises(SystemExit) as exc:
            hil(["figure", *argv, "--out", str(tmp_path)])
        assert exc.value.code == 2
        assert msg in capsys.readouterr().err


@pytest.mark.slow
def test_dask_engine_gives_the_local_engines_trials(tmp_path):
    pytest.importorskip("distributed")
    cfg = [ll.LinkConfig("spread", 2)]
    pts = [{"disparity_db": 6.0, "spread_us": 1.0}]
    local = fc.run_curves(cfg, pts, _args(tmp_path / "local", trials=4, chunk=2))
    dask = fc.run_curves(cfg, pts, _args(tmp_path / "dask", trials=4, chunk=3, engine="dask", jobs=1))
    assert dask == local
