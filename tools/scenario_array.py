"""``[radio.array]`` of a scenario: the baselines' wideband array as the world builds it (docs/baselines.md).

The array's nominal geometry is the mission's ``[baselines.aoa]`` (what the UAV carries and assumes); the scenario
says how far the built array is from it: per-element calibration errors g_n = 10^(ε_n/20)·e^{jφ_n},
ε_n ~ N(0, ``gain_error_db``²), φ_n ~ N(0, ``phase_error_deg``²), drawn once per seed
(``rf_emulator.array.UavArray.build``), and the UEs' wideband SRS power relative to their narrowband power.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ArraySpec:
    """σ of the phase (deg) and gain (dB) calibration errors; the wideband SRS power offset (dB)."""

    phase_error_deg: float = 5.0
    gain_error_db: float = 0.5
    power_offset_db: float = 0.0


def parse_array(t) -> ArraySpec:
    """``[radio.array]`` from a ``tools.scenario._Table`` (errors name ``radio.array.KEY``)."""
    spec = ArraySpec(
        phase_error_deg=t.number("phase_error_deg", 5.0, lo=0.0, hi=180.0),
        gain_error_db=t.number("gain_error_db", 0.5, lo=0.0, hi=20.0),
        power_offset_db=t.number("power_offset_db", 0.0, lo=-40.0, hi=40.0),
    )
    t.finish()
    return spec
