"""The onboard mission end to end on ``ci_smoke`` with the real autopilot: arducopter flies, all UEs are found.

Needs ``ARDUCOPTER=/path/to/arducopter``; skipped otherwise. The scenario's ``[uav] autopilot = "ardupilot"``
makes ``tools.world.build_vehicle`` fly a real arducopter through the SIM_JSON bridge.
"""

from __future__ import annotations

import os

import pytest

from sitl.ardupilot.launcher import ARDUCOPTER_ENV

pytestmark = [
    pytest.mark.arducopter,
    pytest.mark.slow,
    pytest.mark.skipif(not os.environ.get(ARDUCOPTER_ENV),
                       reason=f"no arducopter SITL binary: set {ARDUCOPTER_ENV}=/path/to/arducopter to fly this"),
]


def test_ci_smoke_with_arducopter_finds_every_ue(tmp_path):
    import dataclasses

    from tools import runner
    from tools.scenario import load

    sc = load("ci_smoke")
    sc = dataclasses.replace(sc, uav=dataclasses.replace(sc.uav, autopilot="ardupilot"))
    result = runner.run(sc, tmp_path / "run", progress=False)
    summary = result.summary
    assert [u["id"] for u in summary["ues"] if not u["found"]] == [], summary
    assert all(u["identified"] for u in summary["ues"]), summary
