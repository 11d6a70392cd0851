"""``[environment.car]``: the car as geometry or the constant TR 38.901 loss, checked and built into the scene."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tools import scenario as sc
from tools import world


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "car.toml"
    p.write_text('extends = "helifly_6ue"\nname = "car"\n' + text)
    return p


def test_helifly_car_is_geometry_holding_ue4_to_ue6():
    s = sc.load("helifly_6ue")
    assert s.environment.car.model == "geometry" and s.environment.car.heading_deg == 120.0
    scene = world.build_rf_scene(s, world.streams(s)["scene"])
    car = scene.env.car
    assert car is not None
    for ue in s.ues:
        assert car.contains(np.array(ue.path[0][1:])) == (ue.placement == "car")


def test_constant_model_stays_selectable(tmp_path):
    s = sc.load(write(tmp_path, '[environment.car]\nmodel = "constant"\n'))
    assert s.environment.car.model == "constant"
    assert world.build_rf_scene(s, world.streams(s)["scene"]).env.car is None


@pytest.mark.parametrize("text, key, why", [
    ('[environment.car]\ncentre = [30.0, 30.0]\n', "ue[3].position", "outside environment.car's cabin"),
    ('[environment.car]\nbelt_m = 1.6\n', "environment.car.belt_m", "floor_m < belt_m < height_m"),
    ('[environment.car]\nmodel = "cloud"\n', "environment.car.model", "must be one of"),
    ('[environment.car]\nheadng_deg = 3.0\n', "environment.car.headng_deg", "did you mean 'heading_deg'"),
])  # fmt: skip
def test_bad_car_names_the_key(tmp_path, text, key, why):
    with pytest.raises(sc.ScenarioError) as e:
        sc.load(write(tmp_path, text))
    assert key in str(e.value) and why in str(e.value)
