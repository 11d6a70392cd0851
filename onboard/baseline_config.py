"""``[baselines]`` of mission.toml: the AoA and TDoA benchmark localisers of paper §V-C (docs/baselines.md).

::

    [baselines]
    methods = ["aoa", "tdoa"]     # which baselines the UAV computes beside the proposed method ([]: none)
    c_srs = 25                    # wideband SRS: C_SRS (B_SRS 0), 25 → 104 RBs = 37.44 MHz (Table 6.4.1.4.3-1)
    n_rb_grid = 106               # its grid (a 40 MHz carrier at 30 kHz)
    sample_rate_hz = 61.44e6      # ≤ 61.44e6, the AD9361's limit
    min_snr_db = 10.0             # occasions whose delay-profile peak is below this are not used
    uri = ""                      # libiio URI of the wideband array ("": the SDR's own URI, `onboard fly --sdr`)
    device = "lawnhil-array"      # its IIO device (2N scan elements: I and Q of each element)
    [baselines.aoa]
    geometry = "uca"              # "uca" | "ula" (body frame; docs/baselines.md)
    elements = 6
    spacing_m = 0.0625            # neighbouring elements (λ/2 at 2.4 GHz)
    calibration_deg = []          # the onboard's measured per-element phase offsets (deg), divided out; [] none
    [baselines.tdoa]
    ta_period_s = 0.0             # the network's TA update period when known (fits the UE drift's sawtooth); 0 unknown
    fit_slope = true              # fit a residual clock slope α
    f_scale_m = 3.0               # soft-L1 scale of the ToA fit (m)

The parser takes the mission's ``_Table`` (``onboard.config_table``) so errors name ``baselines.KEY``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

METHODS = ("aoa", "tdoa")


@dataclass(frozen=True)
class AoaConfig:
    geometry: str = "uca"
    elements: int = 6
    spacing_m: float = 0.0625
    calibration_deg: tuple[float, ...] = ()


@dataclass(frozen=True)
class TdoaConfig:
    ta_period_s: float = 0.0
    fit_slope: bool = True
    f_scale_m: float = 3.0


@dataclass(frozen=True)
class BaselinesConfig:
    methods: tuple[str, ...] = ()
    c_srs: int = 25
    n_rb_grid: int = 106
    sample_rate_hz: float = 61.44e6
    min_snr_db: float = 10.0
    uri: str = ""
    device: str = "lawnhil-array"
    aoa: AoaConfig = field(default_factory=AoaConfig)
    tdoa: TdoaConfig = field(default_factory=TdoaConfig)


def _device(t) -> str:
    name = t.string("device", "lawnhil-array")
    if not name.strip():
        raise t.error("device", "the array's IIO device name must not be empty")
    return name


def parse_baselines(t) -> BaselinesConfig:
    """``[baselines]`` from a ``onboard.config_table._Table``."""
    methods = t.raw("methods", [])
    if not isinstance(methods, list) or any(m not in METHODS for m in methods) or len(set(methods)) != len(methods):
        raise t.error("methods", f"expected a list of distinct names out of {METHODS}, got {methods!r}")
    a = t.table("aoa")
    cal = a.raw("calibration_deg", [])
    elements = a.integer("elements", 6, lo=2, hi=64)
    if not isinstance(cal, list) or any(isinstance(c, bool) or not isinstance(c, int | float) for c in cal) \
            or len(cal) not in (0, elements):  # fmt: skip
        raise a.error("calibration_deg", f"expected [] or {elements} phase offsets in degrees, got {cal!r}")
    aoa = AoaConfig(geometry=a.string("geometry", "uca", choices=("uca", "ula")), elements=elements,
                    spacing_m=a.number("spacing_m", 0.0625, lo=0.0, lo_open=True, hi=2.0),
                    calibration_deg=tuple(float(c) for c in cal))  # fmt: skip
    a.finish()
    d = t.table("tdoa")
    fit_slope = d.raw("fit_slope", True)
    if not isinstance(fit_slope, bool):
        raise d.error("fit_slope", f"expected true or false, got {fit_slope!r}")
    tdoa = TdoaConfig(ta_period_s=d.number("ta_period_s", 0.0, lo=0.0, hi=3600.0, why=" (0: unknown)"),
                      fit_slope=fit_slope, f_scale_m=d.number("f_scale_m", 3.0, lo=0.0, lo_open=True, hi=1000.0))
    d.finish()
    c = BaselinesConfig(
        methods=tuple(methods), c_srs=t.integer("c_srs", 25, lo=0, hi=63),
        n_rb_grid=t.integer("n_rb_grid", 106, lo=1, hi=273),
        sample_rate_hz=t.number("sample_rate_hz", 61.44e6, lo=0.0, lo_open=True, hi=61.44e6,
                                why=" (the AD9361's limit)"),
        min_snr_db=t.number("min_snr_db", 10.0, lo=-20.0, hi=60.0), aoa=aoa, tdoa=tdoa,
        uri=t.string("uri", ""), device=_device(t),
    )  # fmt: skip
    t.finish()
    return c
