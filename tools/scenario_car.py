"""``[environment.car]`` of a scenario: the car the in-car UEs sit in — TR 38.901's constant O2I loss or the
geometry of :class:`rf_emulator.car.Car` (whose defaults and sources are the one place they are set) — parsed with
every key checked, and the check that every UE placed in the car starts inside its cabin."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from rf_emulator.car import Car

#: rf_emulator.car.Car's defaults (a C-segment hatchback, with their sources there): the one place they are set
_CAR = {f.name: f.default for f in dataclasses.fields(Car) if f.default is not dataclasses.MISSING}


@dataclass(frozen=True)
class CarSpec:
    """``[environment.car]``: the car of the UEs placed in one. ``model`` "constant" (TR 38.901 §7.4.3.2: one loss
    per UE, μ 9 dB σ 5 dB) or "geometry" (``rf_emulator.car.Car``: body, windows, floor and ground, per link);
    the rest are the geometry's (ENU centre m, heading degrees clockwise from north, sizes and heights m)."""

    model: str = "constant"
    centre: tuple[float, float] = (0.0, 0.0)
    heading_deg: float = _CAR["heading_deg"]
    length_m: float = _CAR["length_m"]
    width_m: float = _CAR["width_m"]
    height_m: float = _CAR["height_m"]
    floor_m: float = _CAR["floor_m"]
    belt_m: float = _CAR["belt_m"]
    glass_m: float = _CAR["glass_m"]
    ground: str = _CAR["ground"]
    windscreen_x_m: float = _CAR["windscreen_x_m"]
    windscreen_rake_deg: float = _CAR["windscreen_rake_deg"]
    rear_x_m: float = _CAR["rear_x_m"]
    rear_rake_deg: float = _CAR["rear_rake_deg"]


CAR_MODELS = ("constant", "geometry")
CAR_GROUNDS = ("medium_dry_ground", "very_dry_ground", "wet_ground")


def car_geometry(car: CarSpec) -> dict:
    """The keyword arguments of ``rf_emulator.car.Car`` of a ``[environment.car]`` table."""
    return {f.name: getattr(car, f.name) for f in dataclasses.fields(car) if f.name != "model"}


def check_in_car(top: Any, ues, car: CarSpec | None) -> None:
    """With the car as geometry every UE placed in it must start inside its box (else the geometry is wrong)."""
    if car is None or car.model != "geometry":
        return
    try:
        geo = Car(**car_geometry(car))
    except ValueError as e:
        raise top.error("environment.car", str(e)) from None
    h = math.radians(car.heading_deg)
    for i, ue in enumerate(ues):
        if ue.placement != "car":
            continue
        e, n, u = ue.path[0][1:]
        if not geo.contains((e, n, u)):
            de, dn = e - car.centre[0], n - car.centre[1]
            x, y = de * math.sin(h) + dn * math.cos(h), -de * math.cos(h) + dn * math.sin(h)
            raise top.error(f"ue[{i}].position", f"UE {ue.id!r} is placed in the car but lies outside "
                            f"environment.car's cabin (car frame x = {x:.2f} m, y = {y:.2f} m, up {u:.2f} m; the car "
                            f"is {car.length_m:g} × {car.width_m:g} m, floor {car.floor_m:g} m, roof "
                            f"{car.height_m:g} m, raked windscreen and rear window)")


def parse_car(t: Any) -> CarSpec:
    """``[environment.car]`` from a ``tools.scenario._Table`` (errors name ``environment.car.KEY``)."""
    d = CarSpec()
    model = t.string("model", d.model, choices=CAR_MODELS)
    spec = CarSpec(
        model=model,
        centre=t.vector("centre", 2) if model == "geometry" else t.vector("centre", 2, d.centre),
        heading_deg=t.number("heading_deg", d.heading_deg, lo=-360.0, hi=360.0),
        length_m=t.number("length_m", d.length_m, lo=1.0, hi=20.0),
        width_m=t.number("width_m", d.width_m, lo=1.0, hi=5.0),
        height_m=t.number("height_m", d.height_m, lo=0.5, hi=5.0),
        floor_m=t.number("floor_m", d.floor_m, lo=0.0, lo_open=True, hi=2.0),
        belt_m=t.number("belt_m", d.belt_m, lo=0.0, lo_open=True, hi=4.0),
        glass_m=t.number("glass_m", d.glass_m, lo=0.0, lo_open=True, hi=0.05),
        ground=t.string("ground", d.ground, choices=CAR_GROUNDS),
        windscreen_x_m=t.number("windscreen_x_m", d.windscreen_x_m, lo=-10.0, hi=10.0),
        windscreen_rake_deg=t.number("windscreen_rake_deg", d.windscreen_rake_deg, lo=0.0, hi=80.0),
        rear_x_m=t.number("rear_x_m", d.rear_x_m, lo=-10.0, hi=10.0),
        rear_rake_deg=t.number("rear_rake_deg", d.rear_rake_deg, lo=0.0, hi=80.0),
    )
    if not spec.floor_m < spec.belt_m < spec.height_m:
        raise t.error("belt_m", f"need floor_m < belt_m < height_m, got {spec.floor_m:g}, {spec.belt_m:g}, "
                                f"{spec.height_m:g}")  # fmt: skip
    t.finish()
    return spec
