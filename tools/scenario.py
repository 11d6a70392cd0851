"""Scenario files: the TOML schema of a harness run, ``extends``, validation.

A scenario describes one world: where it is (origin), the cell (gNB, carrier, the SRS defaults), the UEs
(position or path, SRS configuration, power, antenna, outdoors or in a car), the propagation
environment (TR 38.901 model, obstacles as extruded polygons, delay spread), wind, the UAV (home, battery),
the radio hardware (Pluto receive chain, LO error, capture interval), faults, the seed, and the ``[mission]``
table that the onboard stack receives as its ``mission.toml``. ``scenarios/README.md`` documents every key.

``load(path_or_name)`` reads a file (or a shipped scenario by name), resolves ``extends`` (tables merge key by
key, everything else — scalars and arrays, ``[[ue]]`` included — is replaced), validates and returns a frozen
:class:`Scenario`. Every error is a :class:`ScenarioError` naming the file, the key and the reason.

Frames and units: local positions are ENU metres about ``origin`` (east, north, up; ``up`` of a UE is its
height above the origin's altitude); geodetic conversions use pymap3d. Frequencies in Hz, powers in dBm,
times in seconds of simulation time.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

from tools.scenario_array import ArraySpec, parse_array
from tools.scenario_car import CarSpec, check_in_car, parse_car
from tools.scenario_checks import Checks, check_ues_in_area, parse_checks
from tools.scenario_faults import Faults, parse_faults

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"
DEFAULT_SCENARIO = "helifly_6ue"

LOS_MODES = ("auto", "los", "nlos")
SHADOWING_ANCHORS = ("uav", "ue")  # rf_emulator.scene.SHADOWING_ANCHORS
MODELS = ("RMa", "UMa", "UMi")
PLACEMENTS = ("outdoor", "car")
TURBULENCE = ("none", "light", "moderate", "severe")
GAIN_MODES = ("manual", "slow_attack", "fast_attack")


class ScenarioError(ValueError):
    """A scenario that cannot be used: names the file, the key and the reason."""

    def __init__(self, source: str, key: str, reason: str):
        self.source, self.key, self.reason = source, key, reason
        super().__init__(f"{source}: {key or '(top level)'}: {reason}")


# --------------------------------------------------------------------------------------------------------------
# configuration dataclasses


@dataclass(frozen=True)
class Origin:
    """Geodetic origin of the local ENU frame (WGS84; alt is ellipsoidal height, m)."""

    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(frozen=True)
class Gnb:
    """The serving cell: where its gNB stands (ENU m) and what it transmits on.

    UEs apply timing advance toward ``position`` (paper §III-C: τ = τ' − TA), which is what misaligns their SRS
    at the UAV. ``n_rb`` is the carrier bandwidth in resource blocks, centred on ``carrier_hz`` (receiver
    contract: subcarrier k sits at (k − 6·n_rb)·Δf in baseband).
    """

    position: tuple[float, float, float]
    carrier_hz: float
    numerology: int
    n_rb: int


@dataclass(frozen=True)
class Antenna:
    """A UE antenna: a half-wave dipole; ``orientation_deg`` (azimuth, elevation) or None for random (§V-A)."""

    kind: str = "dipole"
    orientation_deg: tuple[float, float] | None = None


@dataclass(frozen=True)
class Ue:
    """One UE: identity, where it is, what it transmits.

    ``path`` holds (t, e, n, u) waypoints, linearly interpolated and held at both ends; a static UE has a single
    waypoint at t = 0. ``srs`` holds the UE's SRS configuration as ``onboard.nr.SrsConfig`` keyword arguments
    (the scenario's ``[srs]`` defaults merged with the UE's own ``srs`` table). ``cfo_hz`` None means drawn from
    the scenario generator (a few hundred Hz, rf_emulator's default distribution).
    """

    id: str
    path: tuple[tuple[float, float, float, float], ...]
    srs: Mapping[str, Any]
    power_dbm: float
    placement: str
    antenna: Antenna
    cfo_hz: float | None
    drift_ppm: float
    traffic: bool

    @property
    def position(self) -> tuple[float, float, float]:
        """ENU position at t = 0 (m)."""
        return self.position_at(0.0)

    @property
    def is_static(self) -> bool:
        return len(self.path) == 1

    def position_at(self, t: float) -> tuple[float, float, float]:
        """ENU position (m) at sim time ``t`` (s): piecewise linear along ``path``, held beyond its ends."""
        pts = self.path
        if t <= pts[0][0] or len(pts) == 1:
            return pts[0][1:]
        for (t0, *a), (t1, *b) in zip(pts[:-1], pts[1:]):
            if t <= t1:
                f = (t - t0) / (t1 - t0)
                return tuple(float(x + f * (y - x)) for x, y in zip(a, b))  # type: ignore[return-value]
        return pts[-1][1:]


@dataclass(frozen=True)
class Obstacle:
    """A building or other blocker: a polygon (ENU east/north m, ≥ 3 vertices) extruded from the ground."""

    name: str
    polygon: tuple[tuple[float, float], ...]
    height_m: float


@dataclass(frozen=True)
class Interferer:
    """A narrowband non-SRS emitter with a slowly varying envelope (the false-positive case of §IV-D): a carrier at
    ``offset_hz`` from the scenario carrier, envelope 1 + depth·g(t) varying over ``coherence_s``."""

    position: tuple[float, float, float]
    power_dbm: float
    offset_hz: float
    depth: float
    coherence_s: float


@dataclass(frozen=True)
class Environment:
    """Propagation: TR 38.901 scenario model, LOS rule, delay spread, shadowing, obstacles.

    ``los``: "auto" takes LOS from the geometry when there are obstacles and from the 38.901 LOS probability
    otherwise; "los"/"nlos" force it. ``delay_spread_s`` None means the model's median (38.901 Table 7.5-6).
    ``shadowing_anchor``: "uav" evaluates the shadowing field at the UAV's position, "ue" at the UE's (38.901
    §7.6.3.1; a per-link constant for a static UE); see rf_emulator.scene.Environment.
    """

    model: str
    los: str
    delay_spread_s: float | None
    shadowing: bool
    k_factor_db: float | None
    obstacles: tuple[Obstacle, ...]
    shadowing_anchor: str = "uav"
    car: CarSpec | None = None


@dataclass(frozen=True)
class Wind:
    """Steady wind (speed m/s, blowing FROM ``direction_deg``, clockwise from north) plus turbulence."""

    speed_ms: float = 0.0
    direction_deg: float = 0.0
    turbulence: str = "none"


@dataclass(frozen=True)
class Battery:
    """The UAV's LiPo pack: cells in series, capacity (mAh) and initial state of charge (0…1)."""

    cells: int = 4
    capacity_mah: float = 5200.0
    charge: float = 1.0


AUTOPILOTS = ("builtin", "ardupilot")


@dataclass(frozen=True)
class Uav:
    """UAV home (ENU m about the origin; ``up`` is ground height there, the UAV starts there facing north).

    ``autopilot`` is ``"builtin"`` (sitl's ArduCopter-compatible autopilot, no binary needed) or ``"ardupilot"``
    (a real arducopter through the SIM_JSON bridge, docs/ardupilot.md); ``arducopter`` is that binary's path
    (None: the ``ARDUCOPTER`` environment variable).  ``params`` are ArduCopter parameters set after boot
    (``sitl.params`` names of the release the built-in autopilot is, or their aliases; ranges checked).
    """

    home: tuple[float, float, float]
    battery: Battery
    autopilot: str = "builtin"
    arducopter: str | None = None
    params: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))


@dataclass(frozen=True)
class Radio:
    """The UAV's receiver hardware (an ADALM-Pluto Rev C with two RX channels).

    ``capture_interval_s`` is the time from one rx() capture start to the next (buffer length plus the
    USB/processing gap: 1 s in the paper's field system, §VI-B); 0 means continuous (each buffer starts where the
    previous ended). ``lo_error_ppm`` is the crystal's frequency error (None: drawn, ±25 ppm). ``dc_offset`` is the
    rms residual DC offset as a fraction of full scale (None: the AD9361 model's default).
    """

    noise_figure_db: float
    lo_error_ppm: float | None
    capture_interval_s: float
    dc_offset: float | None
    full_scale_dbm: float | None
    #: ``[radio.array]``: the baselines' wideband array as built (calibration errors; tools.scenario_array)
    array: ArraySpec = ArraySpec()


@dataclass(frozen=True)
class Scenario:
    """A whole validated scenario (see the module docstring and ``scenarios/README.md``)."""

    name: str
    description: str
    source: str
    seed: int
    origin: Origin
    gnb: Gnb
    srs_defaults: Mapping[str, Any]
    ues: tuple[Ue, ...]
    environment: Environment
    interferers: tuple[Interferer, ...]
    wind: Wind
    uav: Uav
    radio: Radio
    faults: Faults
    time_limit_s: float
    mission: Mapping[str, Any] = field(repr=False)
    extends: tuple[str, ...] = ()
    checks: Checks = Checks()
    #: what validation let through with a warning (``[checks]``, tools.scenario_checks); ``hil run`` prints them
    warnings: tuple[str, ...] = ()

    def ue(self, ue_id: str) -> Ue:
        for ue in self.ues:
            if ue.id == str(ue_id):
                return ue
        raise KeyError(ue_id)

    def with_seed(self, seed: int) -> Scenario:
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ScenarioError(self.source, "seed", f"must be a non-negative integer, got {seed!r}")
        return replace(self, seed=seed)

    def mission_dict(self) -> dict[str, Any]:
        """What onboard receives as its mission.toml: the ``[mission]`` table, completed by the network's part.

        The harness plays the network (§III-A: the UAV is handed the SRS configuration of every active UE and the
        a-priori area). Keys the scenario's ``[mission]`` leaves out are filled in: ``area.centre`` and
        ``area.ground_alt_m`` from ``origin``; ``radio.carrier_hz`` and ``radio.n_rb_grid`` from ``gnb``;
        ``[[ue]]`` from the scenario's UEs (id and SRS configuration). Keys it gives are kept as given — a
        scenario may hand the UAV a wrong configuration on purpose. Returns a plain, deep-copied dict.
        """
        m = thaw(self.mission)
        area = m.setdefault("area", {})
        if isinstance(area, dict):
            area.setdefault("centre", [self.origin.lat_deg, self.origin.lon_deg])
            area.setdefault("ground_alt_m", self.origin.alt_m)
        radio = m.setdefault("radio", {})
        if isinstance(radio, dict):
            radio.setdefault("carrier_hz", self.gnb.carrier_hz)
            radio.setdefault("n_rb_grid", self.gnb.n_rb)
        if "ue" not in m:
            m["ue"] = [{"id": ue.id, "srs": thaw(ue.srs)} for ue in self.ues]
        return m

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable view (for summary.json and the world log's metadata)."""
        return _to_plain(self)


# --------------------------------------------------------------------------------------------------------------
# freezing helpers


def freeze(obj: Any) -> Any:
    """Read-only deep copy: dicts become MappingProxyType, lists tuples."""
    if isinstance(obj, Mapping):
        return MappingProxyType({k: freeze(v) for k, v in obj.items()})
    if isinstance(obj, list | tuple):
        return tuple(freeze(v) for v in obj)
    return obj


def thaw(obj: Any) -> Any:
    """Inverse of :func:`freeze`: plain dicts and lists (a deep copy)."""
    if isinstance(obj, Mapping):
        return {k: thaw(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [thaw(v) for v in obj]
    return obj


def _to_plain(obj: Any) -> Any:
    if hasattr(obj, "__dataclass_fields__"):
        return {name: _to_plain(getattr(obj, name)) for name in obj.__dataclass_fields__}
    if isinstance(obj, Mapping):
        return {str(k): _to_plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_to_plain(v) for v in obj]
    return obj


# --------------------------------------------------------------------------------------------------------------
# reading tables with precise errors


_REQUIRED = object()


class _Table:
    """A TOML table being validated: typed getters that raise ScenarioError with the full key path."""

    def __init__(self, data: Mapping[str, Any], where: _Where, path: str):
        self.data, self.where, self.path = data, where, path
        self.used: set[str] = set()

    def key(self, name: str | int) -> str:
        if isinstance(name, int):
            return f"{self.path}[{name}]"
        return f"{self.path}.{name}" if self.path else name

    def error(self, name: str | int | None, reason: str) -> ScenarioError:
        key = self.path if name is None else self.key(name)
        return ScenarioError(self.where.source_of(key), key, reason)

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = _REQUIRED) -> Any:
        self.used.add(name)
        if name not in self.data:
            if default is _REQUIRED:
                raise self.error(name, "is required")
            return default
        return self.data[name]

    def number(self, name: str, default: Any = _REQUIRED, lo: float | None = None, hi: float | None = None,
               lo_open: bool = False, why: str = "") -> Any:
        value = self.raw(name, default)
        if value is default and name not in self.data:
            return value
        return self._check_number(name, value, lo, hi, lo_open, why)

    def _check_number(self, name, value, lo, hi, lo_open, why):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(name, f"must be a number, got {_show(value)}")
        value = float(value)
        if not math.isfinite(value):
            raise self.error(name, f"must be finite, got {value}")
        suffix = f" ({why})" if why else ""
        if lo is not None and (value < lo or (lo_open and value == lo)):
            raise self.error(name, f"must be {'>' if lo_open else '≥'} {lo:g}, got {value:g}{suffix}")
        if hi is not None and value > hi:
            raise self.error(name, f"must be ≤ {hi:g}, got {value:g}{suffix}")
        return value

    def integer(self, name: str, default: Any = _REQUIRED, lo: int | None = None, hi: int | None = None) -> Any:
        value = self.raw(name, default)
        if value is default and name not in self.data:
            return value
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(name, f"must be an integer, got {_show(value)}")
        if lo is not None and value < lo:
            raise self.error(name, f"must be ≥ {lo}, got {value}")
        if hi is not None and value > hi:
            raise self.error(name, f"must be ≤ {hi}, got {value}")
        return value

    def string(self, name: str, default: Any = _REQUIRED, choices: Sequence[str] | None = None) -> Any:
        value = self.raw(name, default)
        if value is default and name not in self.data:
            return value
        if not isinstance(value, str):
            raise self.error(name, f"must be a string, got {_show(value)}")
        if choices is not None and value not in choices:
            raise self.error(name, f"must be one of {', '.join(map(repr, choices))}, got {value!r}")
        return value

    def boolean(self, name: str, default: Any = _REQUIRED) -> Any:
        value = self.raw(name, default)
        if value is default and name not in self.data:
            return value
        if not isinstance(value, bool):
            raise self.error(name, f"must be true or false, got {_show(value)}")
        return value

    def vector(self, name: str, n: int | tuple[int, ...], default: Any = _REQUIRED) -> Any:
        value = self.raw(name, default)
        if value is default and name not in self.data:
            return value
        return self._vector(name, value, n)

    def _vector(self, name, value, n):
        sizes = (n,) if isinstance(n, int) else n
        if not isinstance(value, list) or len(value) not in sizes:
            want = " or ".join(str(s) for s in sizes)
            raise self.error(name, f"must be an array of {want} numbers, got {_show(value)}")
        out = []
        for i, v in enumerate(value):
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise self.error(name, f"element {i} must be a finite number, got {_show(v)}")
            out.append(float(v))
        return tuple(out)

    def table(self, name: str, required: bool = False) -> _Table:
        value = self.raw(name, _REQUIRED if required else {})
        if not isinstance(value, Mapping):
            raise self.error(name, f"must be a table, got {_show(value)}")
        return _Table(value, self.where, self.key(name))

    def tables(self, name: str) -> list[_Table]:
        value = self.raw(name, [])
        if isinstance(value, Mapping):
            value = [value]
        if not isinstance(value, list) or not all(isinstance(v, Mapping) for v in value):
            raise self.error(name, f"must be an array of tables ([[{self.key(name)}]]), got {_show(value)}")
        return [_Table(v, self.where, f"{self.key(name)}[{i}]") for i, v in enumerate(value)]

    def finish(self) -> None:
        """Reject keys nobody read: a typo must not be silently ignored."""
        for name in self.data:
            if name not in self.used:
                close = difflib.get_close_matches(name, sorted(self.used), n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise self.error(name, f"unknown key{hint}")


def _uav_params(t: _Table) -> Mapping[str, float]:
    """``[uav] params``: NAME = number, each an ArduCopter parameter of ``sitl.params`` within its range."""
    from sitl.params import PARAM_SPECS, canonical

    out = {}
    for name in list(t.data):
        key = canonical(name)
        spec = PARAM_SPECS.get(key)
        if spec is None:
            close = difflib.get_close_matches(key, sorted(PARAM_SPECS), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise t.error(name, f"not an ArduCopter parameter of the built-in autopilot{hint}")
        value = t.number(name, lo=spec.lo, hi=spec.hi, why=spec.doc)
        if spec.integer and value != round(value):
            raise t.error(name, f"must be an integer ({spec.type_name}), got {value:g}")
        out[key] = value
    t.finish()
    return MappingProxyType(out)


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


class _Where:
    """Which file each key came from after ``extends`` merging (errors cite the file that set the key)."""

    def __init__(self, default: str, provenance: dict[str, str]):
        self.default, self.provenance = default, provenance

    def source_of(self, key: str) -> str:
        probe = key
        while probe:
            if probe in self.provenance:
                return self.provenance[probe]
            cut = max(probe.rfind("."), probe.rfind("["))
            probe = probe[:cut] if cut > 0 else ""
        return self.default


# --------------------------------------------------------------------------------------------------------------
# files and extends


def resolve(path_or_name: str | Path, relative_to: Path | None = None) -> Path:
    """Path of a scenario given a file path or a shipped name (``helifly_6ue``)."""
    text = str(path_or_name)
    candidates: list[Path] = []
    p = Path(text)
    if p.suffix == ".toml" or "/" in text or p.is_absolute():
        candidates.append(p if p.is_absolute() or relative_to is None else relative_to / p)
        if relative_to is not None and not p.is_absolute():
            candidates.append(p)
    else:
        if relative_to is not None:
            candidates.append(relative_to / f"{text}.toml")
        candidates.append(SCENARIO_DIR / f"{text}.toml")
    for c in candidates:
        if c.is_file():
            return c
    shipped = ", ".join(available()) or "none"
    raise ScenarioError(str(path_or_name), "", f"no such scenario file (shipped scenarios: {shipped})")


def available() -> list[str]:
    """Names of the shipped scenarios."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def _read_toml(path: Path) -> dict[str, Any]:
    from onboard.toml_text import NotUtf8Error, decode_toml

    try:
        return tomllib.loads(decode_toml(path.read_bytes()))
    except NotUtf8Error as exc:
        raise ScenarioError(str(path), exc.key, exc.reason) from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(str(path), "", f"not valid TOML: {exc}") from None
    except OSError as exc:
        raise ScenarioError(str(path), "", f"cannot read: {exc.strerror}") from None


def _merge(base: dict, over: Mapping, src: str, prov: dict[str, str], prefix: str = "") -> dict:
    """Tables merge key by key; any other value (scalars, arrays, arrays of tables) replaces."""
    out = dict(base)
    for k, v in over.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _merge(dict(out[k]), v, src, prov, key)
        else:
            out[k] = v
            for old in [p for p in prov if p == key or p.startswith(key + ".") or p.startswith(key + "[")]:
                del prov[old]
        prov.setdefault(key, src)
        if not isinstance(v, Mapping):
            prov[key] = src
    return out


def _load_raw(path: Path, chain: tuple[Path, ...]) -> tuple[dict, dict[str, str], tuple[str, ...]]:
    data = _read_toml(path)
    src = str(path)
    parent_ref = data.pop("extends", None)
    if parent_ref is None:
        prov: dict[str, str] = {}
        return _merge({}, data, src, prov), prov, ()
    if not isinstance(parent_ref, str):
        raise ScenarioError(src, "extends", f"must be a scenario name or path, got {_show(parent_ref)}")
    try:
        parent = resolve(parent_ref, relative_to=path.parent)
    except ScenarioError as exc:
        raise ScenarioError(src, "extends", f"{parent_ref!r}: {exc.reason}") from None
    if parent.resolve() in chain:
        cycle = " → ".join(p.name for p in (*chain, parent.resolve()))
        raise ScenarioError(src, "extends", f"circular extends: {cycle}")
    base, prov, parents = _load_raw(parent, (*chain, parent.resolve()))
    base.pop("name", None)  # a child is its own scenario: name and description are not inherited
    base.pop("description", None)
    merged = _merge(base, data, src, prov)
    return merged, prov, (parent.stem, *parents)


def load(path_or_name: str | Path = DEFAULT_SCENARIO) -> Scenario:
    """Load, merge (``extends``) and validate a scenario file or shipped scenario name."""
    path = resolve(path_or_name)
    data, prov, parents = _load_raw(path, (path.resolve(),))
    return from_dict(data, source=str(path), provenance=prov, default_name=path.stem, extends=parents)


def scenario_toml(scenario: Scenario) -> str | None:
    """The TOML text that rebuilds ``scenario`` with :func:`load` (``hil run`` writes it as the run directory's
    ``scenario.toml``, ``hil view`` reads it back): its source file with ``extends`` merged in, the seed and the
    autopilot as run. None when the scenario did not come from a file (``loads``, ``from_dict``)."""
    path = Path(scenario.source)
    if not path.is_file():
        return None
    data, _, _ = _load_raw(path, (path.resolve(),))
    data["name"] = scenario.name
    data["seed"] = scenario.seed
    uav = data.get("uav") if isinstance(data.get("uav"), dict) else data.setdefault("uav", {})
    uav["autopilot"] = scenario.uav.autopilot
    if scenario.uav.arducopter:
        uav["arducopter"] = scenario.uav.arducopter
    head = f"# scenario {scenario.name} (seed {scenario.seed}) as run, from {path.name} with extends merged\n"
    return head + dump_toml(data)


def loads(text: str, source: str = "<string>", base_dir: Path | None = None) -> Scenario:
    """Validate a scenario given as TOML text (``extends`` resolves against ``base_dir`` then shipped names)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(source, "", f"not valid TOML: {exc}") from None
    prov: dict[str, str] = {}
    parents: tuple[str, ...] = ()
    parent_ref = data.pop("extends", None)
    if parent_ref is not None:
        if not isinstance(parent_ref, str):
            raise ScenarioError(source, "extends", f"must be a scenario name or path, got {_show(parent_ref)}")
        try:
            parent = resolve(parent_ref, relative_to=base_dir)
        except ScenarioError as exc:
            raise ScenarioError(source, "extends", f"{parent_ref!r}: {exc.reason}") from None
        base, prov, grand = _load_raw(parent, (parent.resolve(),))
        base.pop("name", None)
        base.pop("description", None)
        data = _merge(base, data, source, prov)
        parents = (parent.stem, *grand)
    else:
        data = _merge({}, data, source, prov)
    return from_dict(data, source=source, provenance=prov, default_name=Path(source).stem, extends=parents)


# --------------------------------------------------------------------------------------------------------------
# validation


def from_dict(data: Mapping[str, Any], source: str = "<dict>", provenance: dict[str, str] | None = None,
              default_name: str = "scenario", extends: tuple[str, ...] = ()) -> Scenario:
    """Validate an already merged scenario mapping; see ``scenarios/README.md`` for the keys."""
    where = _Where(source, provenance or {})
    top = _Table(data, where, "")

    name = top.string("name", default_name)
    description = top.string("description", "")
    seed = top.integer("seed", 0, lo=0)
    time_limit = top.number("time_limit_s", 1800.0, lo=0.0, lo_open=True)

    t = top.table("origin", required=True)
    origin = Origin(t.number("lat", lo=-90, hi=90), t.number("lon", lo=-180, hi=180),
                    t.number("alt", 0.0, lo=-500, hi=9000))
    t.finish()

    t = top.table("gnb", required=True)
    gnb = Gnb(
        position=t.vector("position", 3),
        carrier_hz=t.number("carrier_hz", lo=70e6, hi=6e9, why="the AD9361 tunes 70 MHz–6 GHz"),
        numerology=int(t.integer("numerology", 1, lo=0, hi=4)),
        n_rb=int(t.integer("n_rb", 10, lo=4, hi=275)),
    )
    t.finish()

    srs_defaults = _srs_table(top.table("srs"))
    srs_defaults.setdefault("mu", gnb.numerology)
    if srs_defaults["mu"] != gnb.numerology:
        raise top.error("srs.mu", f"SRS numerology {srs_defaults['mu']} differs from the carrier's "
                        f"gnb.numerology {gnb.numerology}")

    ue_tables = top.tables("ue")
    if not ue_tables:
        raise top.error("ue", "a scenario needs at least one [[ue]]")
    ues = tuple(_ue(u, i, srs_defaults) for i, u in enumerate(ue_tables))
    seen: dict[str, int] = {}
    slots: dict[tuple, str] = {}
    for i, ue in enumerate(ues):
        if ue.id in seen:
            raise top.error(f"ue[{i}]", f"repeats the id {ue.id!r} of ue[{seen[ue.id]}]")
        seen[ue.id] = i
        slot = tuple(sorted(ue.srs.items()))
        if slot in slots:
            raise top.error("ue", f"UEs {slots[slot]!r} and {ue.id!r} share the same SRS resource (subband and "
                            "cyclic shift): the UAV could not tell them apart (§III-B: one (K_b, η_u) per UE)")
        slots[slot] = ue.id

    environment = _environment(top.table("environment"))
    check_in_car(top, ues, environment.car)
    interferers = tuple(_interferer(t) for t in top.tables("interferer"))

    t = top.table("wind")
    wind = Wind(t.number("speed_ms", 0.0, lo=0, hi=20, why="an F450 cannot fly in more"),
                t.number("direction_deg", 0.0, lo=0, hi=360),
                t.string("turbulence", "none", choices=TURBULENCE))
    t.finish()

    t = top.table("uav")
    b = t.table("battery")
    battery = Battery(int(b.integer("cells", 4, lo=3, hi=6)), b.number("capacity_mah", 5200.0, lo=500, hi=30000),
                      b.number("charge", 1.0, lo=0.0, hi=1.0))
    b.finish()
    home = t.vector("home", (2, 3), (0.0, 0.0, 0.0))
    autopilot = t.string("autopilot", "builtin", choices=AUTOPILOTS)
    arducopter = t.string("arducopter", None)
    uav = Uav(home=home if len(home) == 3 else (*home, 0.0), battery=battery, autopilot=autopilot,
              arducopter=arducopter, params=_uav_params(t.table("params")))
    t.finish()

    t = top.table("radio")
    interval = t.raw("capture_interval_s", 1.0)
    if interval == "continuous":
        interval = 0.0
    else:
        interval = t._check_number("capture_interval_s", interval, 0.0, 60.0, False,
                                   "seconds between capture starts, or \"continuous\"")
    lo_ppm = t.raw("lo_error_ppm", None)
    if lo_ppm is not None:
        lo_ppm = t._check_number("lo_error_ppm", lo_ppm, -100.0, 100.0, False, "a Pluto's TCXO is ±25 ppm")
    full_scale = t.raw("full_scale_dbm", None)
    if full_scale is not None:
        full_scale = t._check_number("full_scale_dbm", full_scale, -100.0, 30.0, False, "")
    radio = Radio(noise_figure_db=t.number("noise_figure_db", 7.0, lo=0, hi=30),
                  lo_error_ppm=lo_ppm, capture_interval_s=interval,
                  dc_offset=None if t.raw("dc_offset", None) is None else
                  t.number("dc_offset", lo=0.0, hi=0.1, why="rms fraction of full scale"),
                  full_scale_dbm=full_scale, array=parse_array(t.table("array")))
    t.finish()

    faults = parse_faults(top.table("faults"), tuple(u.id for u in ues))
    checks = parse_checks(top.table("checks"))

    m = top.raw("mission", _REQUIRED)
    if not isinstance(m, Mapping):
        raise top.error("mission", f"must be a table, got {_show(m)}")
    mission = freeze(dict(m))
    top.finish()

    scenario = Scenario(name=name, description=description, source=source, seed=seed, origin=origin, gnb=gnb,
                        srs_defaults=freeze(srs_defaults), ues=ues, environment=environment,
                        interferers=interferers, wind=wind, uav=uav, radio=radio, faults=faults,
                        time_limit_s=time_limit, mission=mission, extends=extends, checks=checks)
    return _validate_with_onboard(scenario, where)


_SRS_INT_KEYS = {
    "mu": (0, 4), "c_srs": (0, 63), "b_srs": (0, 3), "b_hop": (0, 3), "k_tc": (2, 8), "k_tc_bar": (0, 7),
    "n_cs": (0, 11), "n_id": (0, 1023), "n_shift": (0, 268), "n_rrc": (0, 67), "start_symbol": (0, 13),
    "n_symbols": (1, 4), "repetition": (1, 4), "periodicity": (1, 2560), "offset": (0, 2559),
}
_SRS_STR_KEYS = {"hopping": ("neither", "groupHopping", "sequenceHopping")}


def _srs_table(t: _Table) -> dict[str, Any]:
    """SRS keys as ``onboard.nr.SrsConfig`` takes them (TS 38.211 §6.4.1.4); ranges checked by SrsConfig too."""
    out: dict[str, Any] = {}
    for k in list(t.data):
        if k in _SRS_INT_KEYS:
            lo, hi = _SRS_INT_KEYS[k]
            out[k] = int(t.integer(k, lo=lo, hi=hi))
        elif k in _SRS_STR_KEYS:
            out[k] = t.string(k, choices=_SRS_STR_KEYS[k])
    t.used.update(out)
    t.finish()
    return out


def _ue(t: _Table, index: int, srs_defaults: Mapping[str, Any]) -> Ue:
    raw_id = t.raw("id", f"UE{index + 1}")
    if isinstance(raw_id, bool) or not isinstance(raw_id, str | int):
        raise t.error("id", f"must be a string or integer, got {_show(raw_id)}")
    ue_id = str(raw_id)
    if t.has("position") and t.has("path"):
        raise t.error("path", "give either position or path, not both")
    if t.has("path"):
        raw = t.raw("path")
        if not isinstance(raw, list) or not raw:
            raise t.error("path", "must be a non-empty array of [t, east, north, up] waypoints")
        pts = tuple(t._vector("path", p, 4) for p in raw)
        for i in range(1, len(pts)):
            if pts[i][0] <= pts[i - 1][0]:
                raise t.error("path", f"waypoint times must increase (waypoint {i}: {pts[i][0]:g} s)")
        path = pts
    else:
        pos = t.vector("position", (2, 3))
        path = ((0.0, *pos, 1.0) if len(pos) == 2 else (0.0, *pos),)
    srs = dict(srs_defaults)
    srs.update(_srs_table(t.table("srs")))
    a = t.table("antenna")
    orient = a.vector("orientation_deg", 2, None)
    antenna = Antenna(kind=a.string("kind", "dipole", choices=("dipole", "isotropic")), orientation_deg=orient)
    a.finish()
    cfo = t.raw("cfo_hz", None)
    if cfo is not None:
        cfo = t._check_number("cfo_hz", cfo, -10e3, 10e3, False, "a UE locked to its gNB is within a few hundred Hz")
    ue = Ue(
        id=ue_id,
        path=path,
        srs=freeze(srs),
        power_dbm=t.number("power_dbm", 0.0, lo=-30, hi=26, why="TS 38.101-1 power class 3 is 23 dBm"),
        placement=t.string("placement", "outdoor", choices=PLACEMENTS),
        antenna=antenna,
        cfo_hz=cfo,
        drift_ppm=t.number("drift_ppm", 0.05, lo=0.0, hi=10.0),
        traffic=t.boolean("traffic", False),
    )
    t.finish()
    return ue


def _environment(t: _Table) -> Environment:
    obstacles = []
    for o in t.tables("obstacle"):
        poly_raw = o.raw("polygon")
        if not isinstance(poly_raw, list) or len(poly_raw) < 3:
            raise o.error("polygon", "must be an array of at least 3 [east, north] vertices")
        poly = tuple(o._vector("polygon", v, 2) for v in poly_raw)
        if abs(_area(poly)) < 1e-6:
            raise o.error("polygon", "has zero area")
        height = o.number("height_m", lo=0.0, lo_open=True, hi=1000)
        obstacles.append(Obstacle(name=o.string("name", f"obstacle{len(obstacles)}"), polygon=poly,
                                  height_m=height))
        o.finish()
    ds = t.raw("delay_spread_s", None)
    if ds is not None:
        ds = t._check_number("delay_spread_s", ds, 0.0, 10e-6, False, "38.901 medians are 10 ns–1 µs")
    k = t.raw("k_factor_db", None)
    if k is not None:
        k = t._check_number("k_factor_db", k, -20.0, 40.0, False, "")
    car = parse_car(t.table("car")) if t.has("car") else None
    env = Environment(model=t.string("model", "RMa", choices=MODELS), los=t.string("los", "auto", choices=LOS_MODES),
                      delay_spread_s=ds, shadowing=t.boolean("shadowing", True), k_factor_db=k,
                      obstacles=tuple(obstacles),
                      shadowing_anchor=t.string("shadowing_anchor", "uav", choices=SHADOWING_ANCHORS), car=car)
    t.finish()
    return env


def _area(poly: Sequence[tuple[float, float]]) -> float:
    return 0.5 * sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(poly, (*poly[1:], poly[0])))


def _interferer(t: _Table) -> Interferer:
    pos = t.vector("position", (2, 3))
    out = Interferer(position=pos if len(pos) == 3 else (*pos, 1.0),
                     power_dbm=t.number("power_dbm", lo=-30, hi=40),
                     offset_hz=t.number("offset_hz", 0.0, lo=-30e6, hi=30e6),
                     depth=t.number("depth", 0.5, lo=0.0, hi=0.99),
                     coherence_s=t.number("coherence_s", 0.05, lo=0.0, lo_open=True, hi=100.0))
    t.finish()
    return out


def _validate_with_onboard(scenario: Scenario, where: _Where) -> Scenario:
    """Check the SRS tables (against the carrier's ``gnb.n_rb`` too) and ``[mission]`` with onboard's own validators,
    when those modules are present, and the UEs against the mission's area (``[checks]``); returns the scenario with
    the warnings that let through."""
    try:
        from onboard.nr import SrsConfig
    except ImportError:
        SrsConfig = None  # noqa: N806
    if SrsConfig is not None:
        for i, ue in enumerate(scenario.ues):
            key = f"ue[{i}].srs"
            try:
                why = SrsConfig(**dict(ue.srs)).grid_overflow(scenario.gnb.n_rb)
            except (TypeError, ValueError) as exc:
                raise ScenarioError(where.source_of(key), key, f"invalid SRS configuration: {exc}") from None
            if why:
                raise ScenarioError(where.source_of(key), key, f"{why} (gnb.n_rb = {scenario.gnb.n_rb})")
    try:
        from onboard.mission_config import MissionConfig
    except ImportError:
        return scenario
    try:
        cfg = MissionConfig.from_dict(scenario.mission_dict(), source=f"{scenario.source} [mission]")
    except (TypeError, ValueError) as exc:
        raise ScenarioError(where.source_of("mission"), "mission", str(exc)) from None

    def error(key: str, reason: str) -> ScenarioError:
        return ScenarioError(where.source_of(key), key, reason)

    warnings = check_ues_in_area(scenario, cfg.area, error)
    return replace(scenario, warnings=warnings) if warnings else scenario


# --------------------------------------------------------------------------------------------------------------
# writing TOML (the completed mission handed to ``onboard fly --mission``)


_TOML_ESCAPES = {"\\": "\\\\", '"': '\\"', "\n": "\\n", "\t": "\\t", "\r": "\\r"}


def _toml_value(v: Any, key: str) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"{key}: TOML cannot hold {v}")
        return repr(v)
    if isinstance(v, str):
        return '"' + "".join(_TOML_ESCAPES.get(c) or (f"\\u{ord(c):04x}" if c < " " or c == "\x7f" else c)
                             for c in v) + '"'
    if isinstance(v, Mapping):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x, f'{key}.{k}')}" for k, x in v.items()) + " }"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x, key) for x in v) + "]"
    raise TypeError(f"{key}: cannot write {type(v).__name__} to TOML")


def _toml_key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() else _toml_value(k, k)


def dump_toml(data: Mapping[str, Any], _prefix: str = "") -> str:
    """TOML text of a mapping of tables, arrays of tables and values (``tomllib.loads`` gives it back)."""
    lines: list[str] = []
    tables, arrays = [], []
    for k, v in data.items():
        if isinstance(v, Mapping):
            tables.append((k, v))
        elif isinstance(v, list | tuple) and v and all(isinstance(x, Mapping) for x in v):
            arrays.append((k, v))
        else:
            lines.append(f"{_toml_key(k)} = {_toml_value(v, _prefix + k)}")
    out = "\n".join(lines) + ("\n" if lines else "")
    for k, v in tables:
        name = f"{_prefix}{_toml_key(k)}"
        out += f"\n[{name}]\n" + dump_toml(v, name + ".")
    for k, v in arrays:
        name = f"{_prefix}{_toml_key(k)}"
        for item in v:
            out += f"\n[[{name}]]\n" + dump_toml(item, name + ".")
    return out
