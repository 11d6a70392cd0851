"""``mission.toml``: the mission the network hands the sensing UAV before take-off (paper §III-A, §IV-E).

The a-priori area (centre and polygon, or centre and extent), flight altitude and speed, the SRS
configuration of every UE (§III-B), the radio settings, the detection thresholds (§IV-A, §IV-E:
M_th = γ_th = 0.6), the mean-shift kernel bandwidths (default half the area's width and height,
§V-A), the refinement pattern and the safety limits. ``MissionConfig.from_dict`` validates every key
and raises :class:`MissionConfigError` naming the key and the reason. The harness embeds the same table
as a scenario's ``[mission]``. The full reference is ``docs/mission.md``.

Local frame: east/north metres about the area centre (the *mission origin*), converted with pymap3d.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pymap3d

from onboard.antennas import LegAntennas
from onboard.baseline_config import BaselinesConfig, parse_baselines
from onboard.config_table import MissionConfigError, _pair, _Table, _vectors

__all__ = [
    "AreaConfig",
    "DetectionConfig",
    "FlightConfig",
    "GcsConfig",
    "LocaliseConfig",
    "MavlinkConfig",
    "MissionConfig",
    "MissionConfigError",
    "RadioConfig",
    "RefineConfig",
    "SafetyConfig",
    "UeConfig",
    "load_mission",
]

#: When a UE's refinement ends (``refine.until``): after ``refine.laps`` laps, or after the first lap over which the
#: hexagon's centre (the estimate it follows) moved less than ``refine.converge_m`` (at most ``refine.laps`` laps).
REFINE_UNTIL = ("laps", "converged")

#: The physics estimators behind ``localise.fit_model`` (onboard.localise).
FIT_MODELS = ("log_distance", "dipole", "polarimetric")

SUBCARRIER_SPACING_HZ = 30e3  # numerology 1 (paper §III-B, §V-A)

#: Memory bound on one capture (``radio.buffer_size``): the I/Q a buffer occupies while it is in flight. rx()
#: returns 2 channels of complex128 (32 B per sample); the harness synthesises it in complex128 too (32 B); the
#: flight log's int16 I/Q copy adds 8 B: 72 B per sample. 256 MiB of it allows 3.7 M samples (0.97 s at 3.84 MS/s);
#: 2^24 (the AD9361 driver's limit, 4.4 s) would be 1.2 GB per capture, and held 1.75 GB of RSS with continuous
#: capture (issue #16).
IQ_BYTES_PER_SAMPLE = 72
MAX_IQ_BYTES = 256 << 20
MAX_BUFFER_SIZE = MAX_IQ_BYTES // IQ_BYTES_PER_SAMPLE


# ---------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class AreaConfig:
    """The a-priori search area (paper §III-A): its centre is the mission origin.

    Attributes
    ----------
    centre_lat, centre_lon : float
        Area centre, degrees (WGS-84).
    ground_alt_m : float
        Altitude of the ground at the centre, m AMSL (only for lat/lon ↔ ENU).
    polygon_enu : tuple of (east, north)
        Vertices of the area boundary in metres about the centre, counter-clockwise.
    """

    centre_lat: float
    centre_lon: float
    ground_alt_m: float
    polygon_enu: tuple[tuple[float, float], ...]

    @property
    def width_m(self) -> float:
        """East–west extent of the polygon, m."""
        e = [p[0] for p in self.polygon_enu]
        return max(e) - min(e)

    @property
    def height_m(self) -> float:
        """North–south extent of the polygon, m."""
        n = [p[1] for p in self.polygon_enu]
        return max(n) - min(n)

    def to_enu(self, lat, lon):
        """Geodetic degrees → (east, north) metres about the area centre."""
        e, n, _ = pymap3d.geodetic2enu(lat, lon, self.ground_alt_m, self.centre_lat, self.centre_lon, self.ground_alt_m)
        return e, n

    def to_geodetic(self, east, north):
        """(east, north) metres about the centre → (lat, lon) degrees."""
        lat, lon, _ = pymap3d.enu2geodetic(east, north, 0.0, self.centre_lat, self.centre_lon, self.ground_alt_m)
        return lat, lon


@dataclass(frozen=True)
class FlightConfig:
    """Flight plan numbers (paper §V-A: 25 m altitude, ≤ 6 m/s)."""

    altitude_m: float = 25.0
    speed_m_s: float = 5.0
    acceptance_radius_m: float = 2.0
    arm_timeout_s: float = 180.0
    takeoff_timeout_s: float = 60.0
    max_mission_s: float = 1200.0
    command_timeout_s: float = 1.5
    command_retries: int = 5


@dataclass(frozen=True)
class RefineConfig:
    """Per-UE refinement pattern (§IV-E: a small hexagon around the preliminary estimate).

    ``until = "converged"`` ends a UE's refinement after the first lap over which the centre moved less than
    ``converge_m`` (None: the flight's ``acceptance_radius_m``: a smaller re-centring cannot change the path the
    autopilot flies), ``laps`` being then the most laps flown; ``"laps"`` always flies ``laps`` laps."""

    radius_m: float = 12.0
    laps: int = 1
    timeout_s: float = 150.0
    update_period_s: float = 3.0
    share_m: float = 0.0
    until: str = "laps"
    converge_m: float | None = None


@dataclass(frozen=True)
class UeConfig:
    """One UE: its id and SRS configuration (§III-B; keyword arguments of ``onboard.nr.SrsConfig``)."""

    ue_id: str
    srs: dict = field(default_factory=dict)


@dataclass(frozen=True)
class RadioConfig:
    """Pluto settings (pyadi-iio ``ad9361`` attribute units)."""

    carrier_hz: float = 866e6
    sample_rate_hz: float = 3.84e6
    rf_bandwidth_hz: float = 3.84e6
    gain_mode: str = "manual"
    gains_db: tuple[float, float] = (50.0, 50.0)
    buffer_size: int = 38400
    n_rb_grid: int = 10
    log_iq: bool = True


@dataclass(frozen=True)
class DetectionConfig:
    """Thresholds: M_th (§IV-A) and γ_th (§IV-E, Alg. 2); how γ(dB) is made linear (see ``localise``)."""

    m_th: float = 0.6
    gamma_th: float = 0.6
    gamma_scale: str = "amplitude"
    component_snr_db: float | None = None


@dataclass(frozen=True)
class LocaliseConfig:
    """Mean-shift (Alg. 2) and path-loss fit settings."""

    h_x_m: float
    h_y_m: float
    tolerance_m: float = 0.01
    max_iterations: int = 100
    steer: str = "mean_shift"
    min_measurements: int = 5
    ue_height_m: float = 1.0
    fit_loss: str = "soft_l1"
    fit_f_scale_db: float = 3.0
    occasion_tolerance_s: float = 2.5e-4
    update_period_s: float = 20.0
    fit_bin_s: float = 0.25
    fit_model: str = "log_distance"
    shadowing_sigma_db: float = 4.0
    shadowing_decorrelation_m: float = 37.0
    fit_sigma_db: float = 3.0
    fit_margin_m: float | None = None
    ue_antenna: str = "dipole"
    alg2: str = "all"


@dataclass(frozen=True)
class SafetyConfig:
    """Return-home triggers and link-loss handling."""

    battery_rtl_percent: float = 25.0
    battery_rtl_voltage_v: float = 0.0
    link_lost_s: float = 3.0
    sdr_lost_s: float = 30.0


@dataclass(frozen=True)
class MavlinkConfig:
    """Our MAVLink identity (a companion computer on the vehicle) and the telemetry rates we ask for."""

    source_system: int = 1
    source_component: int = 191
    position_rate_hz: float = 10.0
    status_rate_hz: float = 2.0
    signing_key: str = ""  # MAVLink 2 signing key file (onboard.signing), relative to the mission file; "": unsigned


@dataclass(frozen=True)
class GcsConfig:
    """Ground-station telemetry period (vehicle time)."""

    period_s: float = 1.0


@dataclass(frozen=True)
class MissionConfig:
    """The whole mission (``mission.toml``); build with :meth:`from_dict` or :func:`load_mission`."""

    area: AreaConfig
    ues: tuple[UeConfig, ...]
    localise: LocaliseConfig
    flight: FlightConfig = FlightConfig()
    refine: RefineConfig = RefineConfig()
    radio: RadioConfig = RadioConfig()
    detection: DetectionConfig = DetectionConfig()
    safety: SafetyConfig = SafetyConfig()
    mavlink: MavlinkConfig = MavlinkConfig()
    gcs: GcsConfig = GcsConfig()
    antennas: LegAntennas = LegAntennas()
    baselines: BaselinesConfig = BaselinesConfig()
    name: str = "mission"
    source: str = "<mission>"

    @property
    def ue_ids(self) -> list[str]:
        return [u.ue_id for u in self.ues]

    # -----------------------------------------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: dict, source: str = "<mission>") -> MissionConfig:
        """Validate a mission table (the content of ``mission.toml`` or of a scenario's ``[mission]``).

        Raises
        ------
        MissionConfigError
            Naming ``source: key`` and the reason.
        """
        top = _Table(d, "", source)
        name = top.string("name", "mission")
        area = _area(top.table("area", required=True))
        flight = _flight(top.table("flight"))
        refine = _refine(top.table("refine"))
        ues = _ues(top, source)
        radio = _radio(top.table("radio"))
        _srs_fit(ues, radio, source)
        detection = _detection(top.table("detection"))
        localise = _localise(top.table("localise"), area)
        safety = _safety(top.table("safety"))
        mavlink = _mavlink(top.table("mavlink"), source)
        antennas = _antennas(top.table("antennas"))
        baselines = parse_baselines(top.table("baselines"))
        g = top.table("gcs")
        gcs = GcsConfig(period_s=g.number("period_s", 1.0, lo=0.0, lo_open=True))
        g.finish()
        top.finish()
        return cls(
            area=area, ues=ues, localise=localise, flight=flight, refine=refine, radio=radio, detection=detection,
            safety=safety, mavlink=mavlink, gcs=gcs, antennas=antennas, baselines=baselines, name=name, source=source,
        )  # fmt: skip


def load_mission(path: str | Path) -> MissionConfig:
    """Read and validate ``mission.toml``. A file whose only table is ``[mission]`` (a scenario excerpt) works too."""
    from onboard.toml_text import NotUtf8Error, decode_toml

    path = Path(path)
    try:
        d = tomllib.loads(decode_toml(path.read_bytes()))
    except OSError as e:
        raise MissionConfigError(f"{path}: cannot read: {e.strerror or e}") from e
    except NotUtf8Error as e:
        raise MissionConfigError(f"{path}: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise MissionConfigError(f"{path}: not valid TOML: {e}") from e
    if set(d) == {"mission"} and isinstance(d["mission"], dict):
        d = d["mission"]
    return MissionConfig.from_dict(d, source=str(path))


# ---------------------------------------------------------------------------------------------------------------
def _area(t: _Table) -> AreaConfig:
    lat, lon = _pair(t, "centre", what="[lat, lon] in degrees")
    if not -90 <= lat <= 90 or not -180 <= lon <= 180:
        raise t.error("centre", f"latitude must be in [-90, 90] and longitude in [-180, 180], got {[lat, lon]}")
    ground = t.number("ground_alt_m", 0.0, lo=-500.0, hi=9000.0)
    given = [k for k in ("polygon", "polygon_m", "extent_m") if t.has(k)]
    if len(given) != 1:
        raise t.error(
            "polygon",
            "give exactly one of polygon ([[lat, lon], …]), polygon_m ([[east, north], …] m about the centre) "
            f"or extent_m ([width, height] m); got {given or 'none'}",
        )
    kind = given[0]
    if kind == "extent_m":
        w, h = _pair(t, "extent_m", what="[width_east_m, height_north_m]")
        if w <= 0 or h <= 0:
            raise t.error("extent_m", f"width and height must be > 0 m, got {[w, h]}")
        poly = [(-w / 2, -h / 2), (w / 2, -h / 2), (w / 2, h / 2), (-w / 2, h / 2)]
    else:
        raw = t.raw(kind)
        if not isinstance(raw, list) or len(raw) < 3:
            raise t.error(kind, f"expected a list of at least 3 vertices, got {raw!r}")
        pts = []
        for i, p in enumerate(raw):
            if (
                not isinstance(p, list | tuple)
                or len(p) != 2
                or not all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in p)
            ):
                raise t.error(f"{kind}[{i}]", f"expected two numbers, got {p!r}")
            pts.append((float(p[0]), float(p[1])))
        if kind == "polygon":
            for i, (plat, plon) in enumerate(pts):
                if not -90 <= plat <= 90 or not -180 <= plon <= 180:
                    raise t.error(f"polygon[{i}]", f"not a [lat, lon] in degrees: {[plat, plon]}")
            e, n, _ = pymap3d.geodetic2enu(
                np.array([p[0] for p in pts]), np.array([p[1] for p in pts]), ground, lat, lon, ground
            )
            pts = list(zip(np.asarray(e).tolist(), np.asarray(n).tolist()))
        arr = np.array(pts)
        signed = 0.5 * float(np.sum(arr[:, 0] * np.roll(arr[:, 1], -1) - np.roll(arr[:, 0], -1) * arr[:, 1]))
        if abs(signed) < 1.0:
            raise t.error(kind, "the polygon encloses no area (< 1 m²)")
        if signed < 0:
            pts = pts[::-1]
        poly = pts
        span = max(np.ptp(arr[:, 0]), np.ptp(arr[:, 1]))
        if span > 20e3:
            raise t.error(kind, f"the area spans {span / 1e3:.1f} km; a small UAV mission covers at most 20 km")
    t.finish()
    return AreaConfig(lat, lon, ground, tuple((float(e), float(n)) for e, n in poly))


def _flight(t: _Table) -> FlightConfig:
    c = FlightConfig(
        altitude_m=t.number("altitude_m", 25.0, lo=2.0, hi=120.0, why=" (above home; §V-A flies 25 m)"),
        speed_m_s=t.number("speed_m_s", 5.0, lo=0.5, hi=15.0, why=" (the paper flies at most 6 m/s)"),
        acceptance_radius_m=t.number("acceptance_radius_m", 2.0, lo=0.2, hi=20.0),
        arm_timeout_s=t.number("arm_timeout_s", 180.0, lo=1.0),
        takeoff_timeout_s=t.number("takeoff_timeout_s", 60.0, lo=1.0),
        max_mission_s=t.number("max_mission_s", 1200.0, lo=10.0),
        command_timeout_s=t.number("command_timeout_s", 1.5, lo=0.05, hi=30.0),
        command_retries=t.integer("command_retries", 5, lo=0, hi=100),
    )
    t.finish()
    return c


def _refine(t: _Table) -> RefineConfig:
    c = RefineConfig(
        radius_m=t.number("radius_m", 12.0, lo=1.0, hi=500.0, why=" (hexagon circumradius)"),
        laps=t.integer("laps", 1, lo=0, hi=10),
        timeout_s=t.number("timeout_s", 150.0, lo=1.0),
        update_period_s=t.number("update_period_s", 3.0, lo=0.0),
        share_m=t.number("share_m", 0.0, lo=0.0, hi=500.0, why=" (UEs this close share a hexagon)"),
        until=t.string("until", "laps", choices=REFINE_UNTIL),
        converge_m=t.number("converge_m", None, lo=0.0, lo_open=True, hi=500.0,
                            why=" (re-centring below which a lap has converged)"),
    )
    t.finish()
    return c


def _ues(top: _Table, source: str) -> tuple[UeConfig, ...]:
    raw = top.raw("ue")
    if not isinstance(raw, list) or not raw:
        raise top.error("ue", "expected a non-empty array of tables [[ue]] (one per UE, with id and srs)")
    out, seen = [], set()
    for i, u in enumerate(raw):
        t = _Table(u, f"ue[{i}]", source)
        uid = t.raw("id")
        if isinstance(uid, int) and not isinstance(uid, bool):
            uid = str(uid)
        if not isinstance(uid, str) or not uid:
            raise t.error("id", f"expected a non-empty string, got {uid!r}")
        if uid in seen:
            raise t.error("id", f"duplicate UE id {uid!r}")
        seen.add(uid)
        srs = t.raw("srs")
        if not isinstance(srs, dict):
            raise t.error("srs", f"expected a table of SrsConfig fields, got {srs!r}")
        try:
            make_srs_config(srs)
        except ImportError:
            pass  # onboard.nr not available: validated when the receiver is built
        except (TypeError, ValueError) as e:
            raise t.error("srs", str(e)) from e
        t.finish()
        out.append(UeConfig(uid, dict(srs)))
    return tuple(out)


def _srs_fit(ues: tuple[UeConfig, ...], radio: RadioConfig, source: str) -> None:
    """Every UE's SRS within the carrier grid of ``radio.n_rb_grid`` RBs (TS 38.211 §6.4.1.4.3)."""
    for i, u in enumerate(ues):
        try:
            why = make_srs_config(u.srs).grid_overflow(radio.n_rb_grid)
        except ImportError:
            return
        if why:
            raise MissionConfigError(f"{source}: ue[{i}].srs: {why} (radio.n_rb_grid = {radio.n_rb_grid})")


def make_srs_config(srs: dict):
    """Build ``onboard.nr.SrsConfig`` from a mission ``[ue.srs]`` table (its keyword arguments)."""
    from onboard.nr import SrsConfig

    return SrsConfig(**srs)


def _radio(t: _Table) -> RadioConfig:
    fs = t.number("sample_rate_hz", 3.84e6, lo=520.833e3, hi=61.44e6, why=" (AD9361 range)")
    g = t.raw("gain_db", 50.0)
    if isinstance(g, int | float) and not isinstance(g, bool):
        gains = (float(g), float(g))
    else:
        gains = _pair(t, "gain_db", what="a number or [chan0, chan1] in dB")
    for x in gains:
        if not -3.0 <= x <= 71.0:
            raise t.error("gain_db", f"AD9361 receive gain must be in [-3, 71] dB, got {x:g}")
    c = RadioConfig(
        carrier_hz=t.number("carrier_hz", 866e6, lo=70e6, hi=6e9, why=" (AD9361 LO range)"),
        sample_rate_hz=fs,
        rf_bandwidth_hz=t.number("rf_bandwidth_hz", fs, lo=200e3, hi=56e6, why=" (AD9361 range)"),
        gain_mode=t.string("gain_mode", "manual", choices=("manual", "slow_attack", "fast_attack", "hybrid")),
        gains_db=gains,
        buffer_size=t.integer("buffer_size", 38400, lo=1024, hi=MAX_BUFFER_SIZE,
                              why=f" ({MAX_IQ_BYTES >> 20} MiB of I/Q per capture at {IQ_BYTES_PER_SAMPLE} B "
                                  "per sample)"),
        n_rb_grid=t.integer(
            "n_rb_grid", max(1, int(fs // (12 * SUBCARRIER_SPACING_HZ))), lo=1, hi=275, why=" (TS 38.101 grid)"
        ),
        log_iq=t.boolean("log_iq", True),
    )
    if c.n_rb_grid * 12 * SUBCARRIER_SPACING_HZ > fs:
        raise t.error("n_rb_grid", f"{c.n_rb_grid} RB × 12 × 30 kHz exceeds the sample rate {fs:g} Hz")
    t.finish()
    return c


def _detection(t: _Table) -> DetectionConfig:
    c = DetectionConfig(
        m_th=t.number("m_th", 0.6, lo=0.0, hi=1.0, lo_open=True, why=" (§IV-A threshold on M[n] ∈ [0, 1])"),
        gamma_th=t.number("gamma_th", 0.6, lo=0.0, hi=1.0, why=" (§IV-E threshold on normalised γ)"),
        gamma_scale=t.string("gamma_scale", "amplitude", choices=("amplitude", "power")),
        component_snr_db=t.number("component_snr_db", None, lo=-20.0, hi=40.0,
                                  why=" (post-de-spreading SNR gate on a component, dB)"),
    )
    t.finish()
    return c


def _localise(t: _Table, area: AreaConfig) -> LocaliseConfig:
    c = LocaliseConfig(
        h_x_m=t.number("h_x_m", area.width_m / 2, lo=0.0, lo_open=True, why=" (kernel bandwidth, Alg. 2)"),
        h_y_m=t.number("h_y_m", area.height_m / 2, lo=0.0, lo_open=True, why=" (kernel bandwidth, Alg. 2)"),
        tolerance_m=t.number("tolerance_m", 0.01, lo=0.0, lo_open=True, why=" (δ of Alg. 2)"),
        max_iterations=t.integer("max_iterations", 100, lo=1, hi=100000, why=" (i_max of Alg. 2)"),
        steer=t.string("steer", "mean_shift", choices=("mean_shift", "path_loss")),
        min_measurements=t.integer("min_measurements", 5, lo=1),
        ue_height_m=t.number("ue_height_m", 1.0, lo=-50.0, hi=500.0),
        fit_loss=t.string("fit_loss", "soft_l1", choices=("linear", "soft_l1", "huber", "cauchy", "arctan")),
        fit_f_scale_db=t.number("fit_f_scale_db", 3.0, lo=0.0, lo_open=True),
        occasion_tolerance_s=t.number("occasion_tolerance_s", 2.5e-4, lo=0.0),
        update_period_s=t.number("update_period_s", 20.0, lo=0.0, why=" (vehicle time between estimate updates)"),
        fit_bin_s=t.number("fit_bin_s", 0.25, lo=0.0, why=" (0 fits every occasion)"),
        fit_model=t.string("fit_model", "log_distance", choices=FIT_MODELS),
        shadowing_sigma_db=t.number("shadowing_sigma_db", 4.0, lo=0.0, hi=20.0,
                                    why=" (σ_SF of the polarimetric fit's correlated residual; 0: independent)"),
        shadowing_decorrelation_m=t.number("shadowing_decorrelation_m", 37.0, lo=0.0, lo_open=True, hi=1000.0),
        fit_sigma_db=t.number("fit_sigma_db", 3.0, lo=0.0, lo_open=True, hi=30.0,
                              why=" (independent residual of the polarimetric fit)"),
        ue_antenna=t.string("ue_antenna", "dipole", choices=("dipole", "isotropic")),
        alg2=t.string("alg2", "all", choices=("all", "paper", "hexagon")),
        fit_margin_m=t.number("fit_margin_m", None, lo=0.0, hi=10000.0,
                              why=" (how far outside the area's bounding box a fitted UE may lie)"),
    )
    t.finish()
    return c


def _antennas(t: _Table) -> LegAntennas:
    d = LegAntennas()
    kind = t.string("kind", "dipole", choices=("dipole", "isotropic"))
    pos = _vectors(t, "positions_body_m", d.positions_body_m, " (m, body frame: forward, right, down)")
    axes = _vectors(t, "axes_body", d.axes_body, " (dipole axes, body frame)")
    if any(math.hypot(*a) == 0 for a in axes):
        raise t.error("axes_body", "a dipole axis must not be zero")
    t.finish()
    return LegAntennas(pos, axes, isotropic=kind == "isotropic")


def _safety(t: _Table) -> SafetyConfig:
    c = SafetyConfig(
        battery_rtl_percent=t.number("battery_rtl_percent", 25.0, lo=0.0, hi=100.0),
        battery_rtl_voltage_v=t.number("battery_rtl_voltage_v", 0.0, lo=0.0, hi=60.0),
        link_lost_s=t.number("link_lost_s", 3.0, lo=0.1),
        sdr_lost_s=t.number("sdr_lost_s", 30.0, lo=1.0, why=" (s without a working SDR before the search ends)"),
    )
    t.finish()
    return c


def _mavlink(t: _Table, source: str) -> MavlinkConfig:
    key = t.string("signing_key", "")
    if key and not Path(key).is_absolute() and Path(source).is_file():
        key = str(Path(source).parent / key)
    if key:
        from onboard.signing import SigningKeyError, load_signing_key

        try:
            load_signing_key(key)
        except SigningKeyError as exc:
            raise t.error("signing_key", str(exc)) from None
    c = MavlinkConfig(
        signing_key=key,
        source_system=t.integer("source_system", 1, lo=1, hi=255),
        source_component=t.integer("source_component", 191, lo=1, hi=255),
        position_rate_hz=t.number("position_rate_hz", 10.0, lo=0.1, hi=100.0),
        status_rate_hz=t.number("status_rate_hz", 2.0, lo=0.1, hi=50.0),
    )
    t.finish()
    return c
