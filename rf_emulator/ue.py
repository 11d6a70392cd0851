"""Emulated UEs and narrowband interferers (paper §III-B, §V-A; issue: "UEs and network").

A UE transmits its SRS (``onboard.nr.SrsConfig``, the same definitions the receiver listens for) with a transmit
power, a carrier frequency offset, a clock drift corrected by periodic timing-advance updates, a half-wave dipole at
some orientation, and optionally PUSCH-like uplink traffic (QPSK/16-QAM data with DMRS on the slot's other
symbols). Interferers are narrowband emitters with a slowly varying envelope (the false-positive case of §IV-D).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from onboard.nr import SYMBOLS_PER_SLOT, SrsConfig

from .antenna import Dipole, random_dipole


@dataclass(frozen=True)
class Traffic:
    """PUSCH-like traffic on the symbols of a slot the SRS leaves free.

    Parameters
    ----------
    rb_start, n_rb : grid RBs of the allocation (None: the UE's SRS subband).
    duty : fraction of slots carrying traffic (drawn per slot, deterministically from the UE's seed).
    dmrs_symbols : slot symbols carrying DMRS (TS 38.211 §6.4.1.1, type A pos. 2 + additional at 11).
    modulation : "QPSK" or "16QAM".
    power_offset_db : PUSCH power per resource element relative to the SRS's.
    """

    rb_start: int | None = None
    n_rb: int | None = None
    duty: float = 1.0
    dmrs_symbols: tuple[int, ...] = (2, 11)
    modulation: str = "16QAM"
    power_offset_db: float = 0.0

    def __post_init__(self):
        if not 0 <= self.duty <= 1:
            raise ValueError(f"Traffic.duty: {self.duty} outside 0…1")
        if self.modulation not in ("QPSK", "16QAM"):
            raise ValueError(f"Traffic.modulation: {self.modulation!r} not QPSK or 16QAM")
        if any(not 0 <= s < SYMBOLS_PER_SLOT for s in self.dmrs_symbols):
            raise ValueError(f"Traffic.dmrs_symbols: {self.dmrs_symbols} outside 0…13")
        if self.n_rb is not None and self.n_rb < 1:
            raise ValueError(f"Traffic.n_rb: {self.n_rb} must be >= 1")


def _linear_path(waypoints: np.ndarray, t: float) -> np.ndarray:
    w = waypoints
    return np.array([np.interp(t, w[:, 0], w[:, i]) for i in (1, 2, 3)])


@dataclass(frozen=True)
class Ue:
    """One emulated UE.

    Parameters
    ----------
    ue_id : identifier reported in ``link_report`` and the world log.
    srs : its SRS resource.
    position_enu : (3,) m, or ``waypoints`` (K, 4) rows (t_s, e, n, u) for a UE moving along a path (linear
        interpolation, held at the ends).
    tx_power_dbm : SRS transmit power (dBm) during its symbol (uniform by default: power control, §III-B).
    cfo_hz : carrier frequency offset (Hz).
    drift_ppm : clock drift (ppm); the accumulated timing error is reset by a TA update every ``ta_period_s``
        starting at ``ta_phase_s``.
    antenna : the UE's dipole (ENU axis).
    in_car : the UE sits in a car (TR 38.901 O2I car penetration loss).
    traffic : optional PUSCH-like traffic.
    """

    ue_id: int | str
    srs: SrsConfig
    position_enu: np.ndarray | None = None
    waypoints: np.ndarray | None = None
    tx_power_dbm: float = 10.0
    cfo_hz: float = 0.0
    drift_ppm: float = 0.05
    ta_period_s: float = 0.5
    ta_phase_s: float = 0.0
    antenna: Dipole = field(default_factory=lambda: Dipole(np.array([0.0, 0.0, 1.0])))
    in_car: bool = False
    traffic: Traffic | None = None

    def __post_init__(self):
        if (self.position_enu is None) == (self.waypoints is None):
            raise ValueError(f"Ue {self.ue_id}: give exactly one of position_enu or waypoints")
        if self.position_enu is not None:
            p = np.asarray(self.position_enu, float).reshape(-1)
            if p.shape != (3,):
                raise ValueError(f"Ue {self.ue_id}: position_enu needs 3 elements, got {p.shape}")
            object.__setattr__(self, "position_enu", p)
        else:
            w = np.asarray(self.waypoints, float)
            if w.ndim != 2 or w.shape[1] != 4 or len(w) < 1 or np.any(np.diff(w[:, 0]) <= 0):
                raise ValueError(f"Ue {self.ue_id}: waypoints must be (K, 4) rows (t, e, n, u) with increasing t")
            object.__setattr__(self, "waypoints", w)
        if not isinstance(self.srs, SrsConfig):
            raise TypeError(f"Ue {self.ue_id}: srs must be an onboard.nr.SrsConfig")
        if not -30 <= self.tx_power_dbm <= 33:
            raise ValueError(f"Ue {self.ue_id}: tx_power_dbm {self.tx_power_dbm} outside −30…33 dBm (TS 38.101-1)")
        if not abs(self.cfo_hz) <= 10_000:
            raise ValueError(f"Ue {self.ue_id}: cfo_hz {self.cfo_hz} outside ±10 kHz")
        if not abs(self.drift_ppm) <= 10:
            raise ValueError(f"Ue {self.ue_id}: drift_ppm {self.drift_ppm} outside ±10 ppm")
        if not self.ta_period_s > 0:
            raise ValueError(f"Ue {self.ue_id}: ta_period_s must be > 0")

    def position(self, t: float) -> np.ndarray:
        """Position (3,) m ENU at sim time t."""
        if self.position_enu is not None:
            return self.position_enu
        return _linear_path(self.waypoints, t)

    def velocity(self, t: float) -> np.ndarray:
        """Velocity (3,) m/s ENU at t (piecewise constant between waypoints)."""
        if self.position_enu is not None or len(self.waypoints) < 2:
            return np.zeros(3)
        w = self.waypoints
        i = int(np.clip(np.searchsorted(w[:, 0], t) - 1, 0, len(w) - 2))
        if t < w[0, 0] or t > w[-1, 0]:
            return np.zeros(3)
        return (w[i + 1, 1:] - w[i, 1:]) / (w[i + 1, 0] - w[i, 0])

    def timing_error_s(self, t: np.ndarray) -> np.ndarray:
        """Transmit-timing error (s) from clock drift since the last TA update (a fast clock transmits early)."""
        since = np.mod(np.asarray(t, float) - self.ta_phase_s, self.ta_period_s)
        return -self.drift_ppm * 1e-6 * since

    @classmethod
    def random(cls, ue_id, srs: SrsConfig, position_enu, rng: np.random.Generator, **kw) -> Ue:
        """A UE with CFO uniform in ±300 Hz, a dipole at a uniformly random orientation, a random TA phase."""
        kw.setdefault("cfo_hz", float(rng.uniform(-300, 300)))
        kw.setdefault("antenna", random_dipole(rng))
        kw.setdefault("ta_phase_s", float(rng.uniform(0, kw.get("ta_period_s", 0.5))))
        return cls(ue_id=ue_id, srs=srs, position_enu=position_enu, **kw)


@dataclass(frozen=True)
class Interferer:
    """A narrowband emitter: a carrier at ``offset_hz`` from the scene carrier with a slowly varying envelope.

    The complex envelope is 1 + depth·g(t) with g a sum of a few sinusoids below 1/``coherence_s`` Hz and a phase
    wandering at the same rate; it propagates over the direct path with the scene's path loss.
    """

    position_enu: np.ndarray
    offset_hz: float
    power_dbm: float = 0.0
    depth: float = 0.5
    coherence_s: float = 0.05

    def __post_init__(self):
        p = np.asarray(self.position_enu, float).reshape(-1)
        if p.shape != (3,):
            raise ValueError(f"Interferer: position_enu needs 3 elements, got {p.shape}")
        object.__setattr__(self, "position_enu", p)
        if not 0 <= self.depth < 1:
            raise ValueError(f"Interferer.depth {self.depth} outside 0…1")
        if not self.coherence_s > 0:
            raise ValueError("Interferer.coherence_s must be > 0")
