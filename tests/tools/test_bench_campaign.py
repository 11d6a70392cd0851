"""`hil bench campaign --quick`: both campaigns fly and the efficiency is the ratio of their rates."""

from __future__ import annotations

import pytest

from tools import bench_campaign


@pytest.mark.slow
def test_bench_campaign_quick_reports_both_rates():
    r = bench_campaign.run(quick=True)
    one, two = r["workers_1"], r["workers_2"]
    assert (one["jobs"], one["missions"], two["jobs"], two["missions"]) == (1, 1, 2, 2)
    for c in (one, two):
        assert c["wall_s"] > 0 and c["missions_per_hour"] == pytest.approx(c["missions"] / c["wall_s"] * 3600, rel=0.01)
        assert c["sim_per_wall"] > 0
    assert r["parallel_efficiency"] == pytest.approx(two["missions_per_hour"] / (2 * one["missions_per_hour"]),
                                                     abs=1e-3)
    assert 0.2 < r["parallel_efficiency"] < 1.5  # not asserting the goal: the machine may be shared


def test_bench_campaign_link_level_trials_per_core_with_one_and_two_workers():
    r = bench_campaign.link_level(quick=True)
    one, two = r["workers_1"], r["workers_2"]
    assert (one["jobs"], two["jobs"]) == (1, 2) and one["trials"] == two["trials"] == bench_campaign.LINK_TRIALS_QUICK
    for c in (one, two):
        assert c["trials_per_s_per_core"] == pytest.approx(c["trials"] / c["wall_s"] / c["jobs"], rel=0.02)
    assert one["p_misid"] == two["p_misid"]  # the same trials, whichever number of workers
    assert r["trials_per_s_per_core"] == one["trials_per_s_per_core"] > 1.0
    assert r["parallel_efficiency"] == pytest.approx(two["trials_per_s_per_core"] / one["trials_per_s_per_core"],
                                                     abs=2e-3)
