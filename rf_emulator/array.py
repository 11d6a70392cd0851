"""The UAV's multi-element receive array of the AoA/TDoA baselines (paper §V-C; Scazzoli et al.'s AoA array).

Geometry in the body frame (x forward, y right, z down, metres), as ``antenna.UavAntennas``:

- ``"uca"``: a uniform circular array in the body's horizontal plane, element n at azimuth 2πn/N (from body x
  toward body y), radius r = d / (2·sin(π/N)) so neighbouring elements are ``spacing_m`` apart;
- ``"ula"``: a uniform linear array along body y, centred, ``spacing_m`` apart (ambiguous about its axis: the
  cone of directions with the same phase progression).

Elements are isotropic (the UE's dipole pattern still weighs each path). The *true* array of the world carries
per-element calibration errors: a complex factor g_n = 10^(ε_n/20)·e^{jφ_n} with ε_n ~ N(0, σ_gain²) dB and
φ_n ~ N(0, σ_phase²) degrees, drawn once from the scene's generator; the onboard localiser knows only the nominal
geometry (and the calibration table of its mission, if any).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

GEOMETRIES = ("uca", "ula")


def element_positions(geometry: str, elements: int, spacing_m: float, height_m: float = 0.10) -> np.ndarray:
    """(N, 3) body-frame element positions (m) of a ``geometry`` array, ``height_m`` below the centre."""
    if geometry not in GEOMETRIES:
        raise ValueError(f"array geometry {geometry!r} not one of {GEOMETRIES}")
    if not 2 <= int(elements) <= 64:
        raise ValueError(f"array elements {elements} outside 2…64")
    if not 0 < spacing_m <= 2.0:
        raise ValueError(f"array spacing_m {spacing_m} outside (0, 2] m")
    n = int(elements)
    if geometry == "uca":
        r = spacing_m / (2 * math.sin(math.pi / n))
        a = 2 * np.pi * np.arange(n) / n
        return np.stack([r * np.cos(a), r * np.sin(a), np.full(n, height_m)], axis=1)
    y = (np.arange(n) - (n - 1) / 2) * spacing_m
    return np.stack([np.zeros(n), y, np.full(n, height_m)], axis=1)


@dataclass(frozen=True)
class UavArray:
    """An N-element array on the UAV: body-frame positions (N, 3) m and true complex calibration factors (N,)."""

    positions_body: np.ndarray
    calibration: np.ndarray = field(default=None)

    def __post_init__(self):
        p = np.asarray(self.positions_body, float)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) < 2:
            raise ValueError(f"UavArray: positions_body must be (N >= 2, 3), got {p.shape}")
        object.__setattr__(self, "positions_body", p)
        c = np.ones(len(p), complex) if self.calibration is None else np.asarray(self.calibration, complex)
        if c.shape != (len(p),):
            raise ValueError(f"UavArray: calibration must have {len(p)} factors, got {c.shape}")
        object.__setattr__(self, "calibration", c)

    @property
    def n(self) -> int:
        return len(self.positions_body)

    @classmethod
    def build(cls, geometry: str = "uca", elements: int = 6, spacing_m: float = 0.0625,
              phase_error_deg: float = 0.0, gain_error_db: float = 0.0,
              rng: np.random.Generator | None = None) -> UavArray:  # fmt: skip
        """The array of ``geometry`` with calibration errors drawn from ``rng`` (σ in degrees and dB)."""
        pos = element_positions(geometry, elements, spacing_m)
        if (phase_error_deg or gain_error_db) and rng is None:
            raise ValueError("UavArray.build: calibration errors need a generator")
        cal = np.ones(len(pos), complex)
        if phase_error_deg or gain_error_db:
            ph = np.deg2rad(phase_error_deg) * rng.standard_normal(len(pos))
            gd = gain_error_db * rng.standard_normal(len(pos))
            cal = 10 ** (gd / 20) * np.exp(1j * ph)
        return cls(pos, cal)

    def world(self, position_enu: np.ndarray, rotation: np.ndarray) -> np.ndarray:
        """Element positions (N, 3) in ENU for a UAV at ``position_enu`` with body→ENU ``rotation``."""
        return np.asarray(position_enu, float)[None, :] + self.positions_body @ np.asarray(rotation).T
