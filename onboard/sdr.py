"""The SDR port: how the flight software reaches its radio (design.md, "The one hard rule", port 1).

``open_sdr`` gives an object with pyadi-iio's ``adi.ad9361`` receive interface, whatever is behind it:

* an object injected in-process (the harness's virtual Pluto, or a test double) — returned as it is;
* an ``ip:`` URI (``ip:192.168.2.1`` the real Pluto Rev C on the UAV, ``ip:127.0.0.1:30431`` the harness's
  virtual Pluto over libiio's iiod protocol) — opened with ``adi.ad9361(uri)``;
* a recorded ``flight.mcap`` (``mcap:PATH`` or a path ending in ``.mcap``) — :class:`RecordedSdr` replays its
  ``/sdr/iq`` buffers (``onboard.log``'s ``lawnhil.iq.v1``) with their capture time and radio settings.

Nothing else in onboard knows which. :func:`configure` applies an :class:`SdrConfig` in the order the AD9361
wants it (rate and bandwidth before the LO, gain mode before a manual gain); :func:`sdr_settings` reads the
settings back for the flight log's I/Q header. The paper's field setting (§VI-A): LO 866 MHz, 50 dB receive
gain, two RX channels; 3.84 MS/s is the smallest rate with whole-sample cyclic prefixes for a 128-point FFT
(§IV, design.md "Signal chain numbers").
"""

from __future__ import annotations

import atexit
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["RecordedSdr", "ReplayMismatch", "SdrConfig", "SdrUnreachable", "close_sdr", "configure", "open_sdr",
           "open_sdr_within", "sdr_settings"]

GAIN_MODES = ("manual", "fast_attack", "slow_attack", "hybrid")


@dataclass(frozen=True)
class SdrConfig:
    """Receive settings of the Pluto (AD9361 in 2R2T mode).

    Parameters
    ----------
    sample_rate : float, samples/s — AD9361 range 520.833 kS/s (with its FIR) … 61.44 MS/s.
    rx_lo : float, Hz — AD9361 LO range 70 MHz … 6 GHz (the paper flies 866 MHz, §VI-A).
    rx_rf_bandwidth : float, Hz — analogue filter, 200 kHz … 56 MHz.
    gain_control_mode : str — ``manual``, ``fast_attack``, ``slow_attack`` or ``hybrid``, both channels.
    rx_hardwaregain : float, dB — used in ``manual`` mode (−1 … 73 dB below 1.3 GHz; the paper uses 50 dB).
    rx_enabled_channels : tuple of int — complex channels (0 = RX1, 1 = RX2).
    rx_buffer_size : int, samples per channel per ``rx()``.
    """

    sample_rate: float = 3_840_000.0
    rx_lo: float = 866_000_000.0
    rx_rf_bandwidth: float = 3_840_000.0
    gain_control_mode: str = "manual"
    rx_hardwaregain: float = 50.0
    rx_enabled_channels: tuple[int, ...] = (0, 1)
    rx_buffer_size: int = 38_400

    def __post_init__(self):
        if not 520_833 <= self.sample_rate <= 61_440_000:
            raise ValueError(f"SdrConfig.sample_rate {self.sample_rate} S/s outside the AD9361's 520833…61440000")
        if not 70e6 <= self.rx_lo <= 6e9:
            raise ValueError(f"SdrConfig.rx_lo {self.rx_lo} Hz outside the AD9361's 70 MHz…6 GHz")
        if not 200e3 <= self.rx_rf_bandwidth <= 56e6:
            raise ValueError(f"SdrConfig.rx_rf_bandwidth {self.rx_rf_bandwidth} Hz outside 200 kHz…56 MHz")
        if self.gain_control_mode not in GAIN_MODES:
            raise ValueError(f"SdrConfig.gain_control_mode {self.gain_control_mode!r} not one of {GAIN_MODES}")
        if not -10 <= self.rx_hardwaregain <= 73:
            raise ValueError(f"SdrConfig.rx_hardwaregain {self.rx_hardwaregain} dB outside the AD9361's −10…73 dB")
        if not self.rx_enabled_channels or not set(self.rx_enabled_channels) <= {0, 1}:
            raise ValueError(f"SdrConfig.rx_enabled_channels {self.rx_enabled_channels}: a non-empty subset of (0, 1)")
        if not 1 <= self.rx_buffer_size <= 1 << 24:
            raise ValueError(f"SdrConfig.rx_buffer_size {self.rx_buffer_size} outside 1…16777216 samples")


def open_sdr(source):
    """Open the SDR behind ``source``: an injected object, an ``ip:`` URI or a recorded flight.mcap.

    Raises
    ------
    ValueError
        for a string that is none of the accepted forms (names the string and the forms).
    """
    if not isinstance(source, str | Path):
        return source
    text = str(source)
    if text.startswith("mcap:"):
        return RecordedSdr(text[len("mcap:"):])
    if text.endswith(".mcap"):
        return RecordedSdr(text)
    if text.startswith("ip:"):
        import adi  # pyadi-iio, over libiio 0.24's network backend

        sdr = adi.ad9361(uri=text)
        _OPENED.append(sdr)
        return sdr
    raise ValueError(f"open_sdr: {text!r} is not an SDR source; use ip:HOST[:PORT] (a Pluto or the harness's "
                     "virtual Pluto), mcap:PATH or PATH.mcap (a recorded flight), or pass the SDR object itself")


class SdrUnreachable(ConnectionError):
    """The SDR behind a source could not be opened within the allowed time (the message names it and why)."""


def open_sdr_within(source, timeout_s: float = 0.0, every_s: float = 1.0, *, sleep=time.sleep,
                    clock=time.monotonic):
    """:func:`open_sdr`, tried again every ``every_s`` (s) until ``timeout_s`` (s, wall time) has passed.

    A start-up bound, not flight logic (the flight itself never reads the wall clock): a Pluto still booting is
    waited for, an unreachable one ends in :class:`SdrUnreachable` ("SDR ip:…: unreachable after 10.0 s (11
    attempts): No device found") instead of libiio's bare ``Exception``. A ``ValueError`` (a source of no accepted
    form) and an ``ImportError`` are raised at once.
    """
    if not isinstance(source, str | Path):
        return source
    t0, attempts = clock(), 0
    while True:
        attempts += 1
        try:
            return open_sdr(source)
        except (ValueError, ImportError):
            raise
        except Exception as exc:  # noqa: BLE001 - libiio raises bare Exception("No device found"), OSError, ...
            waited = clock() - t0
            if waited + every_s > timeout_s:
                raise SdrUnreachable(f"SDR {source}: unreachable after {waited:.1f} s ({attempts} attempt"
                                     f"{'s' if attempts > 1 else ''}): {type(exc).__name__}: {exc}") from None
        sleep(every_s)


# pyadi-iio SDRs opened here. pylibiio 0.25 frees an iio.Buffer with a pointer into its context: when the two die
# in the same garbage cycle (the context first), iio_buffer_destroy → network_close reads freed memory and the
# process segfaults (measured: exit status 139 on every exit of a process whose SDR sat in a reference cycle; the
# pyadi-iio source notes the same in compat.py). So the SDRs are held here and their buffers released at exit,
# while every context is still alive; close_sdr() releases one earlier.
_OPENED: list = []


def close_sdr(sdr) -> None:
    """Release an SDR: its receive buffer now (while its libiio context lives), then forget it."""
    try:
        sdr.rx_destroy_buffer()
    except Exception:  # noqa: BLE001 - a server gone away: nothing left to release
        pass
    if any(s is sdr for s in _OPENED):
        _OPENED[:] = [s for s in _OPENED if s is not sdr]


@atexit.register
def _release_opened() -> None:
    for sdr in list(_OPENED):
        close_sdr(sdr)


def configure(sdr, cfg: SdrConfig) -> None:
    """Apply ``cfg`` to an ``adi.ad9361``-like SDR (rate, bandwidth, LO, gain modes, gains, channels, buffer)."""
    sdr.sample_rate = int(cfg.sample_rate)
    sdr.rx_rf_bandwidth = int(cfg.rx_rf_bandwidth)
    sdr.rx_lo = int(cfg.rx_lo)
    for ch in (0, 1):
        setattr(sdr, f"gain_control_mode_chan{ch}", cfg.gain_control_mode)
        if cfg.gain_control_mode == "manual":
            setattr(sdr, f"rx_hardwaregain_chan{ch}", float(cfg.rx_hardwaregain))
    sdr.rx_enabled_channels = list(cfg.rx_enabled_channels)
    sdr.rx_buffer_size = int(cfg.rx_buffer_size)


def sdr_settings(sdr) -> dict:
    """The settings of an SDR as the flight log's ``lawnhil.iq.v1`` header records them."""
    return {
        "sample_rate": float(sdr.sample_rate),
        "rx_lo": float(sdr.rx_lo),
        "rx_rf_bandwidth": float(sdr.rx_rf_bandwidth),
        "gain_control_modes": [str(sdr.gain_control_mode_chan0), str(sdr.gain_control_mode_chan1)],
        "hardware_gains": [float(sdr.rx_hardwaregain_chan0), float(sdr.rx_hardwaregain_chan1)],
    }


class ReplayMismatch(Exception):
    """The flight software asks the replayed radio for settings the recording was not made with.

    Not a ``ValueError``/``OSError``: the flight loop treats those from ``rx()`` as a lost buffer and carries on,
    while a replay at other settings cannot go on.
    """


def _per_channel(header: dict, plural: str, singular: str) -> list:
    if plural in header:
        v = header[plural]
        return list(v) if isinstance(v, list | tuple) else [v, v]
    return [header.get(f"{singular}_chan{c}") for c in (0, 1)]


class RecordedSdr:
    """A recorded flight.mcap replayed through the ``adi.ad9361`` interface.

    Each ``rx()`` returns the next recorded buffer; :attr:`capture_time` (s, vehicle time of its first sample)
    and :attr:`header` describe it. Properties read the settings the buffer was recorded with. Settings the
    flight software writes are checked against the recording when written and again at each ``rx()``: a replay
    at another LO, rate, bandwidth, manual gain or buffer length would not be the flight that was recorded, so
    it raises :class:`ReplayMismatch` naming the field. The end of the recording raises ``EOFError``.

    Parameters
    ----------
    path : flight.mcap written by ``onboard.log.FlightLog`` (topic ``/sdr/iq``, encoding ``lawnhil.iq.v1``).
    """

    def __init__(self, path: str | Path):
        from onboard import log as flight_log

        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"RecordedSdr: {self.path} does not exist")
        self._records: Iterator = flight_log.iter_iq(self.path)
        self._next = self._pull()
        if self._next is None:
            raise ValueError(f"RecordedSdr: {self.path} holds no {flight_log.IQ_TOPIC} buffers")
        self.header: dict = dict(self._next.header)
        self.capture_time: float | None = None
        self.buffers_read = 0
        self._requested: dict[str, object] = {}
        self._rx_enabled_channels = list(range(int(self.header.get("n_channels", 2))))
        self._rx_buffer_size = int(self.header["n_samples"])

    def _pull(self):
        return next(self._records, None)

    # ---- settings: read what was recorded, remember what is asked ---------------------------------------------
    def _get(self, key: str):
        return self.header.get(key)

    def _ask(self, key: str, value) -> None:
        self._requested[key] = value
        upcoming = self._next.header if self._next is not None else self.header
        self._check(upcoming, keys=(key,))

    sample_rate = property(lambda s: s._get("sample_rate"), lambda s, v: s._ask("sample_rate", float(v)))
    rx_lo = property(lambda s: s._get("rx_lo"), lambda s, v: s._ask("rx_lo", float(v)))
    rx_rf_bandwidth = property(lambda s: s._get("rx_rf_bandwidth"), lambda s, v: s._ask("rx_rf_bandwidth", float(v)))
    gain_control_mode_chan0 = property(lambda s: _per_channel(s.header, "gain_control_modes", "gain_control_mode")[0],
                                       lambda s, v: s._ask("gain_control_mode_chan0", str(v)))
    gain_control_mode_chan1 = property(lambda s: _per_channel(s.header, "gain_control_modes", "gain_control_mode")[1],
                                       lambda s, v: s._ask("gain_control_mode_chan1", str(v)))
    rx_hardwaregain_chan0 = property(lambda s: _per_channel(s.header, "hardware_gains", "rx_hardwaregain")[0],
                                     lambda s, v: s._ask("rx_hardwaregain_chan0", float(v)))
    rx_hardwaregain_chan1 = property(lambda s: _per_channel(s.header, "hardware_gains", "rx_hardwaregain")[1],
                                     lambda s, v: s._ask("rx_hardwaregain_chan1", float(v)))

    @property
    def rx_enabled_channels(self) -> list[int]:
        return list(self._rx_enabled_channels)

    @rx_enabled_channels.setter
    def rx_enabled_channels(self, value) -> None:
        value = list(value)
        n = int(self.header.get("n_channels", 2))
        if not value or any(c not in range(n) for c in value):
            raise ReplayMismatch(f"RecordedSdr: rx_enabled_channels {value}, the recording has {n} channel(s)")
        self._rx_enabled_channels = value

    @property
    def rx_buffer_size(self) -> int:
        return self._rx_buffer_size

    @rx_buffer_size.setter
    def rx_buffer_size(self, value) -> None:
        self._rx_buffer_size = int(value)
        upcoming = self._next.header if self._next is not None else self.header
        self._check(upcoming, keys=("rx_buffer_size",))

    def rx_destroy_buffer(self) -> None:
        pass

    # ---- buffers -------------------------------------------------------------------------------------------
    def _check(self, header: dict, keys: tuple[str, ...] | None = None) -> None:
        """Compare what the flight software asked (all of it, or ``keys``) with a buffer's recorded settings."""
        seq = header.get("seq", self.buffers_read)
        where = f"RecordedSdr {self.path.name}, buffer seq {seq}"
        recorded = {
            "sample_rate": header.get("sample_rate"),
            "rx_lo": header.get("rx_lo"),
            "rx_rf_bandwidth": header.get("rx_rf_bandwidth"),
        }
        modes = _per_channel(header, "gain_control_modes", "gain_control_mode")
        gains = _per_channel(header, "hardware_gains", "rx_hardwaregain")
        for c in (0, 1):
            recorded[f"gain_control_mode_chan{c}"] = modes[c] if c < len(modes) else None
            if (modes[c] if c < len(modes) else None) == "manual":
                recorded[f"rx_hardwaregain_chan{c}"] = gains[c] if c < len(gains) else None
        for key, asked in self._requested.items():
            if keys is not None and key not in keys:
                continue
            got = recorded.get(key)
            if got is None:
                continue
            same = asked == got if isinstance(asked, str) else abs(float(asked) - float(got)) <= 1e-6 * max(
                1.0, abs(float(got)))
            if not same:
                raise ReplayMismatch(f"{where}: recorded with {key}={got}, the flight software asks {asked}")
        if (keys is None or "rx_buffer_size" in keys) and int(header["n_samples"]) != self._rx_buffer_size:
            raise ReplayMismatch(f"{where}: recorded with {header['n_samples']} samples per buffer, "
                                 f"the flight software asks rx_buffer_size={self._rx_buffer_size}")

    def rx(self):
        """The next recorded buffer: a list of complex arrays (one per enabled channel; one array if only one)."""
        rec = self._next
        if rec is None:
            raise EOFError(f"RecordedSdr: end of {self.path} after {self.buffers_read} buffers")
        self._check(rec.header)
        self.header = dict(rec.header)
        self.capture_time = float(rec.header["capture_time"]) if "capture_time" in rec.header else None
        self.buffers_read += 1
        self._next = self._pull()
        out = [np.asarray(rec.buffers[c], dtype=np.complex128) for c in self._rx_enabled_channels]
        return out[0] if len(out) == 1 else out

    def __iter__(self):
        while self._next is not None:
            yield self.rx()
