"""The fault catalogue: every fault the harness can inject, its parameters (typed, range-checked, with units), and
where it lands (docs/faults.md).

A fault is an event (design.md, "Rehearsal"): a name from :data:`CATALOGUE`, a start (sim time, s), an optional
duration (None: until the end of the run) and its parameters. The same catalogue validates the scenario's
``[[faults.event]]`` tables (``tools.scenario_faults``), the control socket's requests (``hil inject``) and a ground
station's ``SIM_*`` PARAM_SET (:func:`fault_of_param`); ``tools.fault_scheduler`` applies them.

Sinks (``FaultSpec.sink``):

- ``"sitl"``: ArduPilot SITL parameters (ArduCopter 4.7's ``SIM_*`` names and units) set on the vehicle through
  ``vehicle.set_param(name, value)``; the values before the fault are restored at its end.
- ``"router"``: a MAVLink link down, ``vehicle.endpoint.set_link_down(role, down)`` with role "onboard" or "gcs".
- ``"rf"``: the radio side, in rf_emulator: a UE silent (``RfScene.set_ue_active``), lost SDR buffers
  (``VirtualPluto.overflow``), the Pluto's USB link gone (``VirtualPluto.set_usb_connected``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

#: Metres per degree of latitude (WGS84 mean; SIM_GPS1_GLTCH_X/Y are degrees of latitude / longitude).
M_PER_DEG_LAT = 111_320.0


class FaultError(ValueError):
    """A fault request that cannot be used; ``key`` is the offending key (``fault``, a parameter, ``start_s``)."""

    def __init__(self, key: str, reason: str):
        self.key, self.reason = key, reason
        super().__init__(f"{key}: {reason}")


@dataclass(frozen=True)
class Param:
    """One parameter of a fault: type ("float", "int", "str"), range, unit, default (None: required)."""

    name: str
    kind: str = "float"
    lo: float | None = None
    hi: float | None = None
    unit: str = ""
    default: Any = None
    doc: str = ""
    choices: tuple = ()

    def check(self, value: Any) -> Any:
        """The value converted to the parameter's type, or :class:`FaultError` naming the parameter."""
        if self.kind == "str":
            if isinstance(value, bool) or not isinstance(value, str | int):
                raise FaultError(self.name, f"must be a string, got {value!r}")
            value = str(value)
            if self.choices and value not in self.choices:
                raise FaultError(self.name, f"must be one of {', '.join(map(repr, self.choices))}, got {value!r}")
            return value
        if isinstance(value, str):  # from the command line (key=value)
            try:
                value = int(value) if self.kind == "int" else float(value)
            except ValueError:
                raise FaultError(self.name, f"must be {'an integer' if self.kind == 'int' else 'a number'}, "
                                            f"got {value!r}") from None
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise FaultError(self.name, f"must be a number, got {value!r}")
        if self.kind == "int":
            if float(value) != int(value):
                raise FaultError(self.name, f"must be an integer, got {value!r}")
            value = int(value)
        else:
            value = float(value)
        if not math.isfinite(value):
            raise FaultError(self.name, f"must be finite, got {value}")
        unit = f" {self.unit}" if self.unit else ""
        if self.lo is not None and value < self.lo:
            raise FaultError(self.name, f"must be ≥ {self.lo:g}{unit}, got {value:g}")
        if self.hi is not None and value > self.hi:
            raise FaultError(self.name, f"must be ≤ {self.hi:g}{unit}, got {value:g}")
        if self.choices and value not in self.choices:
            raise FaultError(self.name, f"must be one of {', '.join(map(str, self.choices))}, got {value}")
        return value

    def describe(self) -> str:
        rng = ""
        if self.choices:
            rng = "|".join(map(str, self.choices))
        elif self.lo is not None or self.hi is not None:
            rng = f"{'' if self.lo is None else f'{self.lo:g}'}…{'' if self.hi is None else f'{self.hi:g}'}"
        unit = f" {self.unit}" if self.unit else ""
        dflt = "required" if self.default is None else f"default {self.default}"
        return f"{self.name} ({self.kind}{', ' + rng if rng else ''}{unit}; {dflt})"


@dataclass(frozen=True)
class FaultSpec:
    """A fault of the catalogue.

    ``sim_params(params, ctx)`` gives the ``SIM_*`` values to set at the start (sink "sitl"; ``ctx`` has the home
    latitude ``lat_deg``); ``instant`` faults have no duration (a burst); ``target(params)`` names what two events
    must not both act on at once (overlapping events with the same target conflict).
    """

    name: str
    sink: str
    doc: str
    params: tuple[Param, ...] = ()
    sim: tuple[str, ...] = ()
    sim_params: Callable[[Mapping[str, Any], Mapping[str, Any]], dict[str, float]] | None = None
    instant: bool = False
    target: Callable[[Mapping[str, Any]], str] | None = None
    needs_one_of: tuple[str, ...] = ()
    arducopter: str = ""

    def validate(self, params: Mapping[str, Any]) -> dict[str, Any]:
        """Checked parameters with defaults filled in; :class:`FaultError` for an unknown or bad one."""
        known = {p.name: p for p in self.params}
        out: dict[str, Any] = {}
        for k, v in params.items():
            if k not in known:
                hint = f" (parameters: {', '.join(known)})" if known else " (it takes no parameters)"
                raise FaultError(k, f"{self.name} has no parameter {k!r}{hint}")
            out[k] = known[k].check(v)
        for p in self.params:
            if p.name not in out:
                if p.default is None:
                    raise FaultError(p.name, f"{self.name} needs {p.describe()}")
                out[p.name] = p.default
        if self.needs_one_of and not any(k in params for k in self.needs_one_of):
            raise FaultError(self.needs_one_of[0], f"{self.name} needs at least one of {', '.join(self.needs_one_of)}")
        return out

    def target_of(self, params: Mapping[str, Any]) -> str:
        return self.target(params) if self.target is not None else ",".join(self.sim) or self.name


@dataclass(frozen=True)
class FaultRequest:
    """A validated fault event: what, when (sim s), for how long (None: until the end), with which parameters."""

    fault: str
    start_s: float
    duration_s: float | None
    params: Mapping[str, Any] = field(default_factory=dict)
    source: str = "scenario"
    note: str = ""  # where it came from beyond the source (e.g. "mavlink_outages[0]")

    @property
    def end_s(self) -> float:
        return math.inf if self.duration_s is None else self.start_s + self.duration_s

    @property
    def spec(self) -> FaultSpec:
        return CATALOGUE[self.fault]

    def to_dict(self) -> dict[str, Any]:
        return {"fault": self.fault, "start_s": self.start_s, "duration_s": self.duration_s,
                "params": dict(self.params), "source": self.source}


def _glitch(p, ctx):
    lat = math.radians(float(ctx.get("lat_deg", 0.0)))
    return {"SIM_GPS1_GLTCH_X": p["north_m"] / M_PER_DEG_LAT,
            "SIM_GPS1_GLTCH_Y": p["east_m"] / (M_PER_DEG_LAT * max(math.cos(lat), 1e-6))}


def _battery(p, _ctx):
    out = {}
    if p.get("voltage_v") is not None:
        out["SIM_BATT_VOLTAGE"] = p["voltage_v"]
    if p.get("capacity_ah") is not None:
        out["SIM_BATT_CAP_AH"] = p["capacity_ah"]
    return out


_NONE = float("nan")  # an optional parameter left out (validate fills defaults; NaN is never a valid value)

CATALOGUE: dict[str, FaultSpec] = {f.name: f for f in (
    FaultSpec("gnss_loss", "sitl", "the GNSS receiver stops giving fixes (no GPS: EKF failsafe, FS_EKF_ACTION)",
              sim=("SIM_GPS1_ENABLE",), sim_params=lambda p, c: {"SIM_GPS1_ENABLE": 0.0},
              arducopter="SIM_GPS1_ENABLE 0 → GPS lost; EKF failsafe after FS_EKF_THRESH, FS_EKF_ACTION (land)"),
    FaultSpec("gnss_glitch", "sitl", "the GNSS position jumps by an offset (fix kept): the EKF sees a glitch",
              params=(Param("north_m", lo=-1000, hi=1000, unit="m", default=0.0, doc="offset to the north"),
                      Param("east_m", lo=-1000, hi=1000, unit="m", default=0.0, doc="offset to the east")),
              sim=("SIM_GPS1_GLTCH_X", "SIM_GPS1_GLTCH_Y"), sim_params=_glitch, needs_one_of=("north_m", "east_m"),
              arducopter="SIM_GPS1_GLTCH_X/Y (degrees of latitude/longitude) added to the reported position"),
    FaultSpec("battery", "sitl", "the battery sags: a lower pack voltage and/or a smaller capacity",
              params=(Param("voltage_v", lo=0, hi=60, unit="V", default=_NONE, doc="SIM_BATT_VOLTAGE"),
                      Param("capacity_ah", lo=0, hi=100, unit="Ah", default=_NONE, doc="SIM_BATT_CAP_AH")),
              sim=("SIM_BATT_VOLTAGE", "SIM_BATT_CAP_AH"), needs_one_of=("voltage_v", "capacity_ah"),
              sim_params=lambda p, c: {k: v for k, v in _battery(p, c).items() if not math.isnan(v)},
              arducopter="BATT_LOW_VOLT/BATT_CRT_VOLT → BATT_FS_LOW_ACT / BATT_FS_CRT_ACT"),
    FaultSpec("motor", "sitl", "one motor loses thrust (SIM_ENGINE_MUL of its nominal thrust)",
              params=(Param("motor", "int", lo=1, hi=4, default=1, doc="motor number (ArduCopter quad-X order)"),
                      Param("thrust", lo=0, hi=1, default=0.0, doc="fraction of its thrust left")),
              sim=("SIM_ENGINE_FAIL", "SIM_ENGINE_MUL"),
              sim_params=lambda p, c: {"SIM_ENGINE_FAIL": float(1 << (p["motor"] - 1)), "SIM_ENGINE_MUL": p["thrust"]},
              arducopter="SIM_ENGINE_FAIL (motor bit mask) + SIM_ENGINE_MUL; a quad cannot hold attitude on 3"),
    FaultSpec("wind", "sitl", "wind changes: a gust (short) or a new steady wind, with turbulence",
              params=(Param("speed_ms", lo=0, hi=30, unit="m/s", default=None, doc="SIM_WIND_SPD"),
                      Param("direction_deg", lo=0, hi=360, unit="deg", default=0.0, doc="from, SIM_WIND_DIR"),
                      Param("turbulence", lo=0, hi=10, unit="m/s", default=0.0, doc="SIM_WIND_TURB")),
              sim=("SIM_WIND_SPD", "SIM_WIND_DIR", "SIM_WIND_TURB"),
              sim_params=lambda p, c: {"SIM_WIND_SPD": p["speed_ms"], "SIM_WIND_DIR": p["direction_deg"],
                                       "SIM_WIND_TURB": p["turbulence"]},
              arducopter="SIM_WIND_SPD/DIR/TURB"),
    FaultSpec("rc_fail", "sitl", "the RC receiver loses the transmitter (radio failsafe, FS_THR_ENABLE)",
              params=(Param("mode", "int", default=1, choices=(1, 2), doc="1 no pulses, 2 neutral sticks"),),
              sim=("SIM_RC_FAIL",), sim_params=lambda p, c: {"SIM_RC_FAIL": float(p["mode"])},
              arducopter="SIM_RC_FAIL 1/2 → radio failsafe, FS_THR_ENABLE"),
    FaultSpec("onboard_link_down", "router", "the onboard computer ↔ autopilot MAVLink link drops both ways",
              target=lambda p: "link:onboard",
              arducopter="no companion heartbeat; the mission holds, the autopilot flies on (GUID_TIMEOUT)"),
    FaultSpec("gcs_link_down", "router", "every ground-station link drops both ways",
              target=lambda p: "link:gcs", arducopter="GCS failsafe after FS_GCS_TIMEOUT when FS_GCS_ENABLE ≠ 0"),
    FaultSpec("ue_silent", "rf", "a UE stops transmitting (phone idle or off) and comes back at the end",
              params=(Param("ue", "str", default=None, doc="the UE's id in the scenario"),),
              target=lambda p: f"ue:{p['ue']}", arducopter="—"),
    FaultSpec("sdr_overflow", "rf", "a burst of lost SDR buffers (USB/DMA overflow): the next `buffers` "
              "captures are lost", params=(Param("buffers", "int", lo=1, hi=1000, default=4),), instant=True,
              target=lambda p: "sdr:overflow", arducopter="—"),
    FaultSpec("usb_disconnect", "rf", "the Pluto's USB link goes: every rx() during it raises OSError(ENODEV); "
              "the iiod server drops its clients", target=lambda p: "sdr:usb", arducopter="—"),
)}


#: SIM_* parameter → the fault that sets it (for a ground station's PARAM_SET on the event stream).
SIM_PARAM_FAULT: dict[str, str] = {name: f.name for f in CATALOGUE.values() for name in f.sim}


def fault_of_param(name: str) -> str | None:
    """The catalogue fault a ``SIM_*`` parameter belongs to, or None."""
    return SIM_PARAM_FAULT.get(name)


def request(fault: Any, params: Mapping[str, Any] | None = None, *, start_s: float = 0.0,
            duration_s: Any = None, source: str = "scenario", ue_ids: tuple[str, ...] | None = None) -> FaultRequest:
    """A validated :class:`FaultRequest`; :class:`FaultError` naming the key for an unknown fault, a bad parameter
    (type, range, unknown name), a bad start or duration, or a UE that is not in the scenario (``ue_ids``)."""
    if not isinstance(fault, str) or fault not in CATALOGUE:
        raise FaultError("fault", f"unknown fault {fault!r} (known: {', '.join(CATALOGUE)})")
    spec = CATALOGUE[fault]
    if isinstance(start_s, bool) or not isinstance(start_s, int | float) or not math.isfinite(start_s) or start_s < 0:
        raise FaultError("start_s", f"must be a number ≥ 0 s, got {start_s!r}")
    if duration_s is not None:
        if spec.instant:
            raise FaultError("duration_s", f"{fault} is instantaneous (a burst): it takes no duration")
        if isinstance(duration_s, str):
            try:
                duration_s = float(duration_s)
            except ValueError:
                raise FaultError("duration_s", f"must be a number of seconds, got {duration_s!r}") from None
        if (isinstance(duration_s, bool) or not isinstance(duration_s, int | float) or not math.isfinite(duration_s)
                or duration_s <= 0):
            raise FaultError("duration_s", f"must be a number > 0 s, got {duration_s!r}")
        duration_s = float(duration_s)
    checked = spec.validate(dict(params or {}))
    checked = {k: v for k, v in checked.items() if not (isinstance(v, float) and math.isnan(v))}
    if ue_ids is not None and "ue" in checked and checked["ue"] not in ue_ids:
        raise FaultError("ue", f"no UE {checked['ue']!r} in the scenario (UEs: {', '.join(ue_ids)})")
    return FaultRequest(fault, float(start_s), duration_s, checked, source)


def conflicts(a: FaultRequest, b: FaultRequest) -> bool:
    """Whether two events act on the same target (or set the same ``SIM_*`` parameter) at overlapping times;
    instantaneous bursts never conflict (their lost buffers add up)."""
    if a.spec.instant or b.spec.instant:
        return False
    same = a.spec.target_of(a.params) == b.spec.target_of(b.params) or bool(set(a.spec.sim) & set(b.spec.sim))
    return same and a.start_s < b.end_s and b.start_s < a.end_s


def describe() -> list[dict[str, Any]]:
    """The catalogue as JSON-able rows (``hil inject --list``, the control socket's ``list``)."""
    return [{"fault": f.name, "sink": f.sink, "doc": f.doc, "instant": f.instant, "sim_params": list(f.sim),
             "params": [{"name": p.name, "type": p.kind, "lo": p.lo, "hi": p.hi, "unit": p.unit,
                         "default": None if isinstance(p.default, float) and math.isnan(p.default) else p.default,
                         "required": p.default is None, "choices": list(p.choices), "doc": p.doc}
                        for p in f.params]}
            for f in CATALOGUE.values()]
