"""The summary's oracle follows Algorithm 2's stages as the flight ran them (tools.runner._alg2_stage)."""

from __future__ import annotations

from onboard.mission_config import MissionConfig
from tests.onboard.test_flight_peer import mission_dict
from tools.runner import _alg2_stage


def test_stage_of_the_paper_reading_and_none_otherwise():
    paper = MissionConfig.from_dict(mission_dict(ues={"A": None, "B": None}, localise={"alg2": "paper"}))
    every = MissionConfig.from_dict(mission_dict(ues={"A": None}))
    result = {"t_initial": 120.0, "alg2_windows": {"A": [150.0, 190.0, 10.0]}}
    assert _alg2_stage(result, "A", paper) == (120.0, (150.0, 190.0, 10.0))
    assert _alg2_stage(result, "B", paper) == (120.0, None)  # not refined: the initial stage
    assert _alg2_stage(result, "A", every) is None
    assert _alg2_stage({"estimates": {}}, "A", paper) is None  # a log from before the stages
    assert _alg2_stage(result, "A", None) is None
