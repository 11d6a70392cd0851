"""Algorithm 2 by stage (onboard.alg2, §IV-F): which measurements, bandwidths and start each stage uses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.alg2 import select
from onboard.localise import Localiser
from onboard.mission_config import MissionConfig, MissionConfigError
from tests.onboard.test_flight_peer import mission_dict

AREA_H = (50.0, 40.0)


def test_selection_per_stage_paper_reading():
    t = np.arange(0.0, 200.0, 1.0)
    # flying the perimeter: every sample so far, the area's bandwidths
    s = select("paper", t, AREA_H, None, None, None, 5)
    assert s.stage == "all" and s.mask.all() and s.h == AREA_H and s.start is None
    # after the perimeter (ended at 100 s): the initial estimate uses only the perimeter's samples
    s = select("paper", t, AREA_H, 100.0, None, None, 5)
    assert s.stage == "initial" and s.mask.sum() == 101 and not s.mask[t > 100].any() and s.h == AREA_H
    # its refinement (130–160 s, radius 25 m): only those samples, half the hexagon's width and height, from the
    # initial estimate
    s = select("paper", t, AREA_H, 100.0, (130.0, 160.0, 25.0), (3.0, 4.0), 5)
    assert s.stage == "refined" and s.mask.sum() == 31 and s.mask[130] and not s.mask[129] and not s.mask[161]
    assert s.h == pytest.approx((25.0, 25.0 * math.sqrt(3) / 2)) and s.start == (3.0, 4.0)
    # a refinement still being flown: up to now
    s = select("paper", t, AREA_H, 100.0, (190.0, math.inf, 25.0), (3.0, 4.0), 5)
    assert s.stage == "refined" and s.mask.sum() == 10
    # too few samples in it: the initial estimate stands
    s = select("paper", t, AREA_H, 100.0, (198.5, math.inf, 25.0), (3.0, 4.0), 5)
    assert s.stage == "initial"


def test_selection_other_readings():
    t = np.arange(0.0, 200.0, 1.0)
    s = select("all", t, AREA_H, 100.0, (130.0, 160.0, 25.0), (3.0, 4.0), 5)
    assert s.stage == "all" and s.mask.all() and s.h == AREA_H
    s = select("hexagon", t, AREA_H, 100.0, (130.0, 160.0, 25.0), (3.0, 4.0), 5)
    assert s.stage == "refined" and s.mask.sum() == 31 and s.h == AREA_H and s.start is None
    with pytest.raises(ValueError, match="localise.alg2"):
        select("best", t, AREA_H, None, None, None, 5)


def test_mission_key_is_validated():
    cfg = MissionConfig.from_dict(mission_dict(ues={"A": None}, localise={"alg2": "paper"}))
    assert cfg.localise.alg2 == "paper"
    assert MissionConfig.from_dict(mission_dict(ues={"A": None})).localise.alg2 == "all"
    with pytest.raises(MissionConfigError, match="alg2"):
        MissionConfig.from_dict(mission_dict(ues={"A": None}, localise={"alg2": "everything"}))


def _rows(ue, t0, pts, gamma):
    return [(ue, t0 + i, 0, float(g), float(p[0]), float(p[1]), 25.0) for i, (p, g) in enumerate(zip(pts, gamma))]


@pytest.mark.parametrize("reading", ["paper", "all"])
def test_localiser_refined_estimate_uses_only_the_ues_hexagon(reading):
    """A perimeter whose strongest samples sit at a reflection 20 m east of the UE; then a hexagon around the
    initial estimate whose samples peak at the UE. The paper's refined estimate sees only the hexagon."""
    cfg = MissionConfig.from_dict(mission_dict(ues={"A": None}, localise={"alg2": reading}))
    loc = Localiser(cfg, fit_model="log_distance")
    ue, ghost = np.array([0.0, 0.0]), np.array([20.0, 0.0])
    ang = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    perim = np.column_stack([20.0 + 6 * np.cos(ang), 6 * np.sin(ang)])  # circling the ghost
    g_per = -20 * np.log10(np.hypot(*(perim - ghost).T) + 5.0)
    loc.add(_rows("A", 0.0, perim, g_per))
    loc.mark_initial(60.0)
    ini = loc.estimate("A", fit=False)
    assert np.hypot(*(np.array(ini.mean_shift) - ghost)) < 3.0
    hexa = np.column_stack([10.0 * np.cos(ang), 10.0 * np.sin(ang)])  # around the UE, and three samples over it
    hexa = np.vstack([hexa, [[1.0, 0.5], [-0.5, 1.0], [0.3, -0.8]]])
    g_hex = -20 * np.log10(np.hypot(*(hexa - ue).T) + 5.0) - 10.0  # weaker than the ghost (a car's reflection)
    loc.mark_refine("A", 70.0, None, 10.0)
    loc.add(_rows("A", 70.0, hexa, g_hex))
    loc.mark_refine("A", 70.0, 70.0 + len(hexa), 10.0)
    est = loc.estimate("A", fit=False)
    err = float(np.hypot(*(np.array(est.mean_shift) - ue)))
    if reading == "paper":
        assert est.mean_shift_stage == "refined" and est.mean_shift_initial == pytest.approx(ini.mean_shift)
        assert err < 2.0
        assert est.n_valid <= len(hexa)
    else:
        assert est.mean_shift_stage == "all"
        assert err > 15.0  # normalised by the ghost's samples, the hexagon's fall below γ_th
    d = est.to_dict()
    assert d["mean_shift_stage"] == est.mean_shift_stage


@pytest.mark.slow
def test_mission_marks_the_stages_the_paper_reading_uses():
    """A scripted mission (§IV-E): the initial stage ends when the perimeter does; each UE's refined stage runs
    from reaching its hexagon's first vertex (after the transit from the previous one) to completing it."""
    from tests.onboard.test_flight_peer import SIX_UES
    from tests.onboard.test_mission import fly

    res, phases, _, f = fly(mission_dict(SIX_UES, localise={"alg2": "paper"}))
    assert res.phase == "DONE"
    t_refine = next(t for t, p in phases if p == "REFINE")
    assert res.t_initial == pytest.approx(t_refine, abs=1.5)  # INITIAL and REFINE share one turn
    spans = {u: (a, b) for u, a, b in res.refine_log}
    assert sorted(res.alg2_windows) == sorted(SIX_UES)
    for u, (t0, t1, radius) in res.alg2_windows.items():
        a, b = spans[u]
        assert a < t0 < t1 == pytest.approx(b) and radius == 10.0
        est = res.estimates[u]
        assert est.mean_shift_stage == "refined" and est.mean_shift_initial is not None
        ts, _, _ = f.localiser.arrays(u)
        assert est.n_valid <= int(((ts >= t0) & (ts <= t1)).sum())  # only the hexagon's samples
