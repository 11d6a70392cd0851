"""ArduCopter parameters of the built-in autopilot: names, defaults, ranges and MAVLink types, from data.

The table is ``ardupilot_params.json`` next to this module: per parameter its ArduCopter name, the firmware
default of the release named there (:data:`RELEASE`, quad-X multicopter defaults, not SITL's copter.parm), the
``MAV_PARAM_TYPE`` ArduCopter sends it with (AP_Int8 → INT8, AP_Int16 → INT16, AP_Int32 → INT32, AP_Float →
REAL32), ArduPilot's documented range and units, and the source file in ArduPilot's tree.  Where this airframe
is configured differently from the firmware default (a learnt hover throttle, the frame class, the battery
monitor) the entry carries a ``vehicle`` value, and ``fixed`` entries accept only that value.  The entries were
verified against ArduPilot's 4.6 source (the header's ``how_read`` / ``source_commit``); optional ``range_doc``
says where the source has no ``@Range`` or the accepted range is wider, ``sitl_parm`` gives ArduPilot SITL's
``copter.parm`` value where it differs, ``master`` what 4.7-dev renamed (informational, not read by the code).

Other modules add parameters of their own (ArduPilot SITL's ``SIM_*``) with ``extra_specs``::

    Params(overrides, extra_specs=SIM_PARAM_SPECS)

Unlike ArduPilot, which stores any value a ground station sends, ``Params.set`` refuses values outside the
range (the simulation stays inside what its models were built for) and answers with the value it holds.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from importlib import resources

# MAV_PARAM_TYPE numbers (MAVLink common.xml) and the value limits of the integer types
MAV_PARAM_TYPES = {"UINT8": 1, "INT8": 2, "UINT16": 3, "INT16": 4, "UINT32": 5, "INT32": 6, "REAL32": 9}
INT_LIMITS = {"UINT8": (0, 255), "INT8": (-128, 127), "UINT16": (0, 65535), "INT16": (-32768, 32767),
              "UINT32": (0, 2**32 - 1), "INT32": (-2**31, 2**31 - 1)}
DATA_FILE = "ardupilot_params.json"


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: default, accepted range, and how it goes out in PARAM_VALUE.

    Parameters
    ----------
    default : float
        Value after boot (the vehicle's configured value where it differs from the firmware default).
    lo, hi : float
        Accepted range (inclusive); PARAM_SET outside it is refused.
    integer : bool
        Values are rounded to integers.
    doc : str
        One line: meaning and units.
    mav_type : str or None
        ``MAV_PARAM_TYPE`` name (``INT8``, ``INT16``, ``INT32``, ``REAL32`` …); None: INT32 if ``integer``
        else REAL32.
    units, source : str
        ArduPilot's @Units and the file in ArduPilot's tree the entry was read from.
    firmware_default : float or None
        The firmware default when ``default`` is this vehicle's configured value.
    """

    default: float
    lo: float
    hi: float
    integer: bool = False
    doc: str = ""
    mav_type: str | None = None
    units: str = ""
    source: str = ""
    firmware_default: float | None = None

    @property
    def type_name(self) -> str:
        return self.mav_type or ("INT32" if self.integer else "REAL32")

    @property
    def mav_param_type(self) -> int:
        """The ``MAV_PARAM_TYPE`` number PARAM_VALUE carries."""
        return MAV_PARAM_TYPES[self.type_name]


def load_table(text: str | None = None) -> tuple[dict, dict[str, ParamSpec], dict[str, str]]:
    """Parse the parameter data file: (header, specs by name, aliases old/other name → name)."""
    if text is None:
        text = resources.files(__package__).joinpath(DATA_FILE).read_text(encoding="utf-8")
    doc = json.loads(text)
    specs: dict[str, ParamSpec] = {}
    for i, row in enumerate(doc["params"]):
        where = f"{DATA_FILE}: params[{i}]"
        try:
            name, typ, (lo, hi) = row["name"], row["type"], row["range"]
            default = row["default"]
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{where}: needs name, type, range [lo, hi], default ({exc})") from None
        if typ not in MAV_PARAM_TYPES:
            raise ValueError(f"{where} ({name}): type {typ!r} is not a MAV_PARAM_TYPE")
        if name in specs:
            raise ValueError(f"{where}: {name} listed twice")
        value = row.get("vehicle", default)
        if row.get("fixed"):
            lo = hi = value
        specs[name] = ParamSpec(float(value), float(lo), float(hi), typ != "REAL32", row.get("doc", ""), typ,
                                row.get("units", ""), row.get("source", ""),
                                float(default) if "vehicle" in row else None)
    header = {k: v for k, v in doc.items() if k != "params"}
    aliases = dict(doc.get("aliases", {}))
    for old, new in aliases.items():
        if new not in specs:
            raise ValueError(f"{DATA_FILE}: alias {old} names {new}, which is not in params")
    return header, specs, aliases


HEADER, PARAM_SPECS, ALIASES = load_table()
RELEASE: str = HEADER["release"]  # "ArduCopter V4.6.3"
FIRMWARE_VERSION_TUPLE: tuple = tuple(HEADER["firmware_version"])
_FW_TYPES = {"DEV": 0, "ALPHA": 64, "BETA": 128, "RC": 192, "OFFICIAL": 255}
# AUTOPILOT_VERSION.flight_sw_version: major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE
FIRMWARE_VERSION: int = (FIRMWARE_VERSION_TUPLE[0] << 24 | FIRMWARE_VERSION_TUPLE[1] << 16
                         | FIRMWARE_VERSION_TUPLE[2] << 8 | _FW_TYPES[FIRMWARE_VERSION_TUPLE[3]])


def canonical(name: str) -> str:
    """The parameter's name in this release (4.7's MAV_SYSID, MAV_GCS_SYSID, MAV1_*; pre-4.6 GPS_TYPE)."""
    return ALIASES.get(name, name)


class Params:
    """Named parameters with ranges; ``set`` refuses unknown names and out-of-range values.

    Parameters
    ----------
    overrides : mapping, optional
        Values set after boot (any accepted name or alias); a refused one raises ``ValueError`` naming it.
    extra_specs : mapping of name → ParamSpec, optional
        More parameters (e.g. ``SIM_PARAM_SPECS``), listed after this release's own.
    """

    def __init__(self, overrides: Mapping | None = None, extra_specs: Mapping[str, ParamSpec] | None = None):
        self.specs: dict[str, ParamSpec] = dict(PARAM_SPECS)
        for k, s in (extra_specs or {}).items():
            if k in self.specs:
                raise ValueError(f"extra parameter {k} is already an ArduCopter parameter")
            self.specs[k] = s
        self.values = {k: float(s.default) for k, s in self.specs.items()}
        self.names = list(self.specs)
        self.listeners: list[Callable[[str, float], None]] = []
        for k, v in (overrides or {}).items():
            ok, why = self.set(k, v)
            if not ok:
                raise ValueError(f"params.{k}: {why}")

    canonical = staticmethod(canonical)

    def __contains__(self, name: str) -> bool:
        return canonical(name) in self.specs

    def __getitem__(self, name: str) -> float:
        return self.values[canonical(name)]

    def spec(self, name: str) -> ParamSpec:
        return self.specs[canonical(name)]

    def mav_type(self, name: str) -> int:
        """``MAV_PARAM_TYPE`` of a parameter as ArduCopter sends it in PARAM_VALUE."""
        return self.specs[canonical(name)].mav_param_type

    def set(self, name: str, value: float) -> tuple[bool, str]:
        name = canonical(name)
        spec = self.specs.get(name)
        if spec is None:
            return False, "unknown parameter"
        v = float(value)
        if not math.isfinite(v) or not spec.lo <= v <= spec.hi:
            return False, f"{v:g} out of range {spec.lo:g}..{spec.hi:g}"
        if spec.integer:
            v = float(round(v))
        self.values[name] = v
        for fn in self.listeners:
            fn(name, v)
        return True, ""
