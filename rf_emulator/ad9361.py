"""The AD9361 of the virtual Pluto: its limits (sample rate, LO, RF bandwidth, gain table per LO band), the receive
chain's model (``Ad9361RxModel``), its analog low-pass (``AnalogLowpass``), and the driver's attribute parsing."""

from __future__ import annotations

import errno
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.fft
import scipy.signal

FULL_SCALE = 2048  # 12-bit ADC: values −2048…2047
SAMPLE_RATE_MAX = 61_440_000
SAMPLE_RATE_MIN_FIR = 520_833  # 25 MHz / 48 with the FIR decimating by 4 (pyadi-iio always enables it)
SAMPLE_RATE_MIN_NOFIR = 2_083_333  # 25 MHz / 12
LO_MIN, LO_MAX = 70_000_000, 6_000_000_000  # AD9361 (dual-channel Pluto Rev C runs the AD9361 profile)
RF_BW_MIN, RF_BW_MAX = 200_000, 56_000_000
GAIN_MODES = ("manual", "fast_attack", "slow_attack", "hybrid")
_RF_PORTS = "A_BALANCED B_BALANCED C_BALANCED A_N A_P B_N B_P C_N C_P TX_MONITOR1 TX_MONITOR2 TX_MONITOR1_2"


def gain_range_db(lo_hz: float) -> tuple[int, int]:
    """AD9361 full-table RX gain range (dB) for the LO band (driver gain tables: <1.3 GHz, <4 GHz, above)."""
    if lo_hz < 1_300_000_000:
        return (-1, 73)
    if lo_hz < 4_000_000_000:
        return (-3, 71)
    return (-10, 62)


def _einval(what: str) -> OSError:
    return OSError(errno.EINVAL, f"Invalid argument ({what})")


@dataclass(frozen=True)
class Ad9361RxModel:
    """Receive-chain parameters of the AD9361 model.

    Parameters
    ----------
    full_scale_dbm : float, dBm — CW power at the antenna port reaching ADC full scale at 0 dB gain.
    lo_ppm : float, ppm — crystal error shared by LO and sample clock (Pluto XO: ±25 ppm before calibration).
    dc_offset_lsb : float, LSB — rms of the residual DC offset per channel (drawn once per device from its rng).
    agc_target_dbfs : float, dBFS — mean power the slow-attack AGC settles to (driver inner thresholds −10…−12).
    agc_peak_dbfs : float, dBFS — peak level the fast-attack AGC aims at.
    filter_order : int — order of the analog Butterworth low-pass.
    """

    full_scale_dbm: float = 0.0
    lo_ppm: float = 0.0
    dc_offset_lsb: float = 2.0
    agc_target_dbfs: float = -12.0
    agc_peak_dbfs: float = -3.0
    filter_order: int = 3

    def __post_init__(self):
        if not -60 <= self.full_scale_dbm <= 30:
            raise ValueError(f"Ad9361RxModel.full_scale_dbm: {self.full_scale_dbm} outside −60…30 dBm")
        if not abs(self.lo_ppm) <= 100:
            raise ValueError(f"Ad9361RxModel.lo_ppm: {self.lo_ppm} outside ±100 ppm")
        if not 0 <= self.dc_offset_lsb <= 200:
            raise ValueError(f"Ad9361RxModel.dc_offset_lsb: {self.dc_offset_lsb} outside 0…200 LSB")
        if not (-40 <= self.agc_target_dbfs <= 0 and -20 <= self.agc_peak_dbfs <= 0):
            raise ValueError("Ad9361RxModel: AGC targets must be in −40…0 dBFS (mean) and −20…0 dBFS (peak)")
        if self.filter_order not in (1, 2, 3, 4, 5):
            raise ValueError(f"Ad9361RxModel.filter_order: {self.filter_order} not in 1…5")


@dataclass(frozen=True)
class AnalogLowpass:
    """The AD9361's analog receive low-pass (TIA + BBF) as a Butterworth of ``order`` with corner ``corner_hz``.

    Calling it with baseband frequencies (Hz, array) gives the complex response there; hashable, so a scene can
    cache what it filtered with it (``RfScene.synthesise(..., rx_filter=…)``).
    """

    order: int
    corner_hz: float

    def __call__(self, f_hz: np.ndarray) -> np.ndarray:
        z, p, k = scipy.signal.butter(self.order, 2 * np.pi * self.corner_hz, analog=True, output="zpk")
        s = 2j * np.pi * np.asarray(f_hz, float)
        h = np.full(s.shape, complex(k))
        for zero in z:  # H(s) = k Π(s − z) / Π(s − p), evaluated as products (a Butterworth has no zeros)
            h *= s - zero
        for pole in p:
            h /= s - pole
        return h


def _as_number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise Exception("Value must be a float")
    return float(value)


def _parse_int(value: str, what: str) -> int:
    try:
        return int(round(float(str(value).split()[0])))
    except (ValueError, IndexError):
        raise _einval(f"{what}={value!r} is not a number") from None


def _parse_float(value: str, what: str) -> float:
    try:
        return float(str(value).split()[0])
    except (ValueError, IndexError):
        raise _einval(f"{what}={value!r} is not a number") from None
