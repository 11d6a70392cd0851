"""AD9361 receive-chain model and ``VirtualPluto``, a dual-channel ADALM-Pluto Rev C with pyadi-iio's interface.

The onboard stack's SDR port (design: "The one hard rule") is an object with the interface of pyadi-iio's
``adi.ad9361``. ``VirtualPluto`` is that object for the harness: in-process it is handed to onboard directly; over
the network ``rf_emulator.iiod`` serves it with libiio's iiod protocol so that ``adi.ad9361("ip:127.0.0.1")``
builds on the very same state through the ad9361-phy attributes below.

Receive chain (paper §V-B testbed; AD9361 data sheet/driver behaviour), per channel, per ``rx()``:
antenna-port baseband in √W (from ``RfScene.synthesise``, thermal noise included) → analog low-pass (3rd-order
Butterworth, corner ``rx_rf_bandwidth``/2, the TIA + BBF) → gain (manual or AGC) against full scale → DC offset →
12-bit ADC: round, clip I and Q to −2048…2047. The LO and the sample clock share one crystal with ``lo_ppm``
error: the scene is asked for the band at ``rx_lo·(1+ppm·1e-6)`` sampled at ``sample_rate·(1+ppm·1e-6)``.
Where the scene says ``supports_rx_filter`` (``RfScene``) the analog low-pass is handed to it
(``synthesise(..., rx_filter=AnalogLowpass)``) and applied where the signal is made, in its frequency domain (per
OFDM symbol, on the noise pool once); other scenes get it here, by FFT over the buffer with a 64-sample lead.

Full scale: a CW tone of ``full_scale_dbm − gain_db`` dBm at the antenna port has amplitude 2048 (0 dBFS).

Capture timing: ``rx()`` asks ``timeline.next_capture(duration_s) -> t_start_s`` (the harness advances the world
to that instant in lockstep) and samples the scene over [t_start, t_start + rx_buffer_size/sample_rate) with the
UAV pose from ``timeline.pose(t)``. Samples between two rx() calls are lost. ``last_capture_start_s`` holds the
start of the last capture (for the harness and the world log).

Errors (what the device and pyadi-iio do):
- wrong type on the pyadi properties that need one (``rx_lo``, ``rx_rf_bandwidth`` need ``int``, gains need a
  number): ``Exception("Value must be an int")`` / ``Exception("Value must be a float")`` as pyadi-iio raises;
- ``sample_rate`` below 521e3: ``ValueError`` (pyadi-iio's own check);
- a value the driver refuses (out of its range, unknown gain mode, unparsable string):
  ``OSError(errno.EINVAL, "Invalid argument")`` — what pylibiio raises when the attribute write returns −EINVAL;
- bad ``rx_enabled_channels``: ``Exception`` with pyadi-iio's messages;
- the USB link gone (harness fault ``usb_disconnect``, :meth:`VirtualPluto.set_usb_connected`):
  :class:`UsbDisconnected`, an ``OSError(ENODEV)`` as pylibiio raises when a refill finds the device gone.

Harness faults: :meth:`VirtualPluto.overflow` loses the next n captures (``sdr_overflow``),
:meth:`VirtualPluto.set_usb_connected` takes the USB link away for a time window (``usb_disconnect``).

Attribute table for the iiod server (issue 5)
---------------------------------------------
``read_attr(channel, output, attr) -> str`` and ``write_attr(channel, output, attr, value: str)`` read and write
the ad9361-phy attributes in sysfs formatting; ``read_dev_attr(attr)`` / ``write_dev_attr(attr, value)`` for the
device attributes; ``attr_table() -> dict[str, tuple[str, str | None]]`` maps sysfs names (``in_voltage0_hardwaregain``)
to (value, available) for a quick listing. Channels of ad9361-phy modelled (``PHY_CHANNELS``):

====================  ======  ================================================================================
channel               output  attributes (``*_available`` read-only)
====================  ======  ================================================================================
voltage0, voltage1    no      hardwaregain ("71.000000 dB"), hardwaregain_available ("[-3 1 71]", depends on LO),
                              gain_control_mode, gain_control_mode_available ("manual fast_attack slow_attack
                              hybrid"), rf_bandwidth, rf_bandwidth_available ("[200000 1 56000000]"),
                              sampling_frequency, sampling_frequency_available, rssi ("95.25 dB"), rf_port_select
                              ("A_BALANCED"), rf_port_select_available
voltage0 (output)     yes     sampling_frequency, rf_bandwidth, hardwaregain ("-10.000000 dB", TX attenuation)
altvoltage0 (RX_LO)   yes     frequency, frequency_available ("[70000000 1 6000000000]"), powerdown
altvoltage1 (TX_LO)   yes     frequency, frequency_available, powerdown
out                   no      voltage_filter_fir_en ("1"/"0")
====================  ======  ================================================================================

Device attributes: ``filter_fir_config`` (stored as written), ``rx_path_rates``, ``tx_path_rates`` (formatted like
the driver: ``"BBPLL:… DAC:… T2:… T1:… TF:… TXSAMP:…"``), ``ensm_mode``. ``sampling_frequency`` is shared by RX
and TX, ``rf_bandwidth`` and ``gain_control_mode``/``hardwaregain`` are per channel where the driver keeps them
per channel (``rf_bandwidth`` is shared: the AD9361 has one RX analog filter setting for both channels).
In AGC modes a write to ``hardwaregain`` is ignored (pyadi-iio skips it too); its read gives the gain the AGC
chose for the last capture. Data device ``cf-ad9361-lpc`` has scan channels voltage0..3 (I0, Q0, I1, Q1), 12-bit
samples sign-extended in little-endian int16 ("le:S12/16>>0"); ``capture(n, channels)`` returns int16 (len(channels), n)
I and Q planes for a raw buffer read.
"""

from __future__ import annotations

import errno
import threading
from collections.abc import Callable
from typing import Protocol

import numpy as np
import scipy.fft
import scipy.signal

from . import _kernels as _k
from .ad9361 import (  # re-exported: rf_emulator.pluto is their public name
    FULL_SCALE,
    GAIN_MODES,
    LO_MAX,
    LO_MIN,
    RF_BW_MAX,
    RF_BW_MIN,
    SAMPLE_RATE_MAX,
    SAMPLE_RATE_MIN_FIR,
    SAMPLE_RATE_MIN_NOFIR,
    Ad9361RxModel,
    AnalogLowpass,
    _as_number,
    _einval,
    gain_range_db,
)
from .pluto_attrs import PlutoAttributes
from .pose import UavPose

__all__ = ["FULL_SCALE", "GAIN_MODES", "LO_MAX", "LO_MIN", "RF_BW_MAX", "RF_BW_MIN", "SAMPLE_RATE_MAX",
           "SAMPLE_RATE_MIN_FIR", "SAMPLE_RATE_MIN_NOFIR", "Ad9361RxModel", "AnalogLowpass", "StandaloneTimeline",
           "Timeline", "UsbDisconnected", "VirtualPluto", "gain_range_db"]


class Timeline(Protocol):
    """What ``VirtualPluto`` asks the harness: when a capture starts, and where the UAV is during it."""

    def next_capture(self, duration_s: float) -> float: ...  # also takes lost=n: n buffers lost before it

    def pose(self, t: float) -> UavPose: ...


class UsbDisconnected(OSError):
    """``rx()`` while the Pluto's USB link is gone: ``OSError(ENODEV)``, what pylibiio raises when a buffer refill
    fails because the device vanished (``Buffer.refill`` → ``_check_negative`` → ``OSError(-ret)``)."""

    def __init__(self, detail: str = ""):
        super().__init__(errno.ENODEV, "No such device" + (f" ({detail})" if detail else ""))


class StandaloneTimeline:
    """A clock of its own: captures start every ``interval_s`` (0: back to back, i.e. continuous), fixed pose.

    Parameters
    ----------
    interval_s : float, s — time between two capture starts (never less than the capture itself).
    pose : UavPose or callable t -> UavPose — the UAV pose (default: hovering at 25 m over the origin).
    t0_s : float, s — start of the first capture.
    """

    def __init__(self, interval_s: float = 1.0, pose: UavPose | Callable[[float], UavPose] | None = None, t0_s=0.0):
        if not interval_s >= 0:
            raise ValueError(f"StandaloneTimeline: interval_s must be >= 0, got {interval_s}")
        self.interval_s = float(interval_s)
        self._pose = pose if pose is not None else UavPose()
        self.t = float(t0_s)

    def next_capture(self, duration_s: float, lost: int = 0) -> float:
        start = self.t + lost * max(self.interval_s, duration_s)
        self.t = start + max(self.interval_s, duration_s)
        return start

    def pose(self, t: float) -> UavPose:
        return self._pose(t) if callable(self._pose) else self._pose


class VirtualPluto(PlutoAttributes):
    """A dual-channel Pluto Rev C (AD9361) receiving from an ``RfScene``, with ``adi.ad9361``'s interface.

    Parameters
    ----------
    scene : object with ``synthesise(t0_s, n_samples, sample_rate, lo_hz, pose_fn) -> (2, n) complex`` in √W.
    timeline : ``Timeline`` — capture instants and UAV poses; default ``StandaloneTimeline(1.0)``.
    rng : numpy Generator — DC offsets and ADC dither; default ``np.random.default_rng(0)``.
    model : ``Ad9361RxModel`` — receive-chain parameters.
    sample_rate, rx_lo, rx_rf_bandwidth, rx_buffer_size : initial settings (as after power-up with the scenario's
        defaults); the pyadi-iio properties change them.
    """

    _rx_channel_names = ["voltage0", "voltage1", "voltage2", "voltage3"]
    _complex_data = True
    _LEAD = 64  # samples synthesised before the capture to let the analog filter settle

    def __init__(
        self,
        scene,
        timeline: Timeline | None = None,
        rng: np.random.Generator | None = None,
        model: Ad9361RxModel | None = None,
        *,
        sample_rate: int = 3_840_000,
        rx_lo: int = 2_400_000_000,
        rx_rf_bandwidth: int = 3_840_000,
        rx_buffer_size: int = 1024,
    ):
        self.scene = scene
        self.timeline = timeline if timeline is not None else StandaloneTimeline(1.0)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.model = model if model is not None else Ad9361RxModel()
        self._dc = self.model.dc_offset_lsb / np.sqrt(2) * (
            self.rng.standard_normal(2) + 1j * self.rng.standard_normal(2)
        )
        self._fir_enabled = True
        self._sample_rate = 3_840_000
        self._lo = 2_400_000_000
        self._tx_lo = 2_450_000_000
        self._rf_bw = 18_000_000
        self._tx_rf_bw = 18_000_000
        self._tx_gain = -10.0
        self._mode = ["slow_attack", "slow_attack"]
        self._manual_gain = [71.0, 71.0]
        self._agc_gain = [71.0, 71.0]
        self._filter_fir_config = ""
        self._rx_enabled = [0, 1]
        self._rx_buffer_size = 1024
        self._buffer: tuple[int, tuple[int, ...]] | None = None  # (size, channels) of the live buffer
        self.last_capture_start_s: float | None = None
        self.last_input_power_dbm = [float("nan"), float("nan")]
        self._sos_cache: dict[tuple, np.ndarray | None] = {}
        self._overflow = 0  # buffers to lose before the next capture (sdr_overflow fault)
        self._fault_lock = threading.Lock()  # the real-time clock's thread sets faults while rx() runs
        self._usb: list[tuple[float, bool]] = []  # (t, connected) switches (usb_disconnect fault)
        self.sample_rate = sample_rate
        self.rx_lo = rx_lo
        self.rx_rf_bandwidth = rx_rf_bandwidth
        self.rx_buffer_size = rx_buffer_size

    # ------------------------------------------------------------------ pyadi-iio properties
    @property
    def sample_rate(self) -> int:
        """Sample rate of the RX (and TX) path, samples/s."""
        return self._sample_rate

    @sample_rate.setter
    def sample_rate(self, rate):
        if rate < 521e3:
            raise ValueError("Error: Does not currently support sample rates below 521e3")
        self._fir_enabled = True  # pyadi-iio loads a decimating FIR and enables it for every rate
        self._write_rate(str(rate))

    @property
    def rx_lo(self) -> int:
        """Carrier frequency of the RX path, Hz."""
        return self._lo

    @rx_lo.setter
    def rx_lo(self, value):
        if not isinstance(value, int):
            raise Exception("Value must be an int")
        self.write_attr("altvoltage0", True, "frequency", str(value))

    @property
    def tx_lo(self) -> int:
        return self._tx_lo

    @tx_lo.setter
    def tx_lo(self, value):
        if not isinstance(value, int):
            raise Exception("Value must be an int")
        self.write_attr("altvoltage1", True, "frequency", str(value))

    @property
    def rx_rf_bandwidth(self) -> int:
        """Bandwidth of the RX analog front-end filter, Hz (complex: corner at half of it)."""
        return self._rf_bw

    @rx_rf_bandwidth.setter
    def rx_rf_bandwidth(self, value):
        if not isinstance(value, int):
            raise Exception("Value must be an int")
        self.write_attr("voltage0", False, "rf_bandwidth", str(value))

    @property
    def gain_control_mode_chan0(self) -> str:
        """AGC mode of RX channel 0: manual, slow_attack, fast_attack (or hybrid)."""
        return self._mode[0]

    @gain_control_mode_chan0.setter
    def gain_control_mode_chan0(self, value):
        self.write_attr("voltage0", False, "gain_control_mode", str(value))

    @property
    def gain_control_mode_chan1(self) -> str:
        """AGC mode of RX channel 1."""
        return self._mode[1]

    @gain_control_mode_chan1.setter
    def gain_control_mode_chan1(self, value):
        self.write_attr("voltage1", False, "gain_control_mode", str(value))

    @staticmethod
    def _gain_number(g: float) -> int | float:
        return int(g) if float(g).is_integer() else g

    @property
    def rx_hardwaregain_chan0(self) -> int | float:
        """RX gain of channel 0, dB: the manual setting, or in AGC modes the gain applied to the last capture."""
        return self._gain_number(self._rx_gain(0))

    @rx_hardwaregain_chan0.setter
    def rx_hardwaregain_chan0(self, value):
        if self._mode[0] == "manual":
            self.write_attr("voltage0", False, "hardwaregain", repr(_as_number(value, "rx_hardwaregain_chan0")))

    @property
    def rx_hardwaregain_chan1(self) -> int | float:
        """RX gain of channel 1, dB."""
        return self._gain_number(self._rx_gain(1))

    @rx_hardwaregain_chan1.setter
    def rx_hardwaregain_chan1(self, value):
        if self._mode[1] == "manual":
            self.write_attr("voltage1", False, "hardwaregain", repr(_as_number(value, "rx_hardwaregain_chan1")))

    @property
    def rx_channel_names(self) -> list[str]:
        return list(self._rx_channel_names)

    @property
    def rx_enabled_channels(self) -> list[int]:
        """Enabled RX channels (0, 1); takes effect at the next buffer creation, as in pyadi-iio."""
        return list(self._rx_enabled)

    @rx_enabled_channels.setter
    def rx_enabled_channels(self, value):
        if not value:
            raise Exception("rx_enabled_channels cannot be empty")
        if not isinstance(value, list):
            raise Exception("rx_enabled_channels must be a list")
        if not all(isinstance(x, int) for x in value) and not all(isinstance(x, str) for x in value):
            raise Exception("rx_enabled_channels must be a list of integers or list of channel names")
        if isinstance(value[0], str):
            idx = []
            for name in value:
                if name not in self._rx_channel_names:
                    raise Exception(f"Invalid channel name: {name}. Must be one of {self._rx_channel_names}")
                idx.append(self._rx_channel_names.index(name))
            value = sorted(set(idx))
        elif max(value) > len(self._rx_channel_names) / 2 - 1 or min(value) < 0:
            raise Exception("RX mapping exceeds available channels")
        self._rx_enabled = list(value)

    @property
    def rx_buffer_size(self) -> int:
        """Samples per channel per rx(); takes effect at the next buffer creation (after rx_destroy_buffer)."""
        return self._rx_buffer_size

    @rx_buffer_size.setter
    def rx_buffer_size(self, value):
        self._rx_buffer_size = value

    def rx_destroy_buffer(self) -> None:
        """Drop the live buffer; the next rx() creates one with the current size and channels."""
        self._buffer = None

    # ------------------------------------------------------------------ harness faults
    def overflow(self, buffers: int) -> None:
        """Lose the next ``buffers`` captures (a USB/DMA overflow burst, the ``sdr_overflow`` fault): the next rx()
        returns the capture after them, the timeline told ``lost=n`` (it moves the world on, the onboard stack
        sees the gap), as the scenario's random ``sdr_buffer_loss`` does."""
        if int(buffers) < 0:
            raise ValueError(f"VirtualPluto.overflow: buffers must be ≥ 0, got {buffers}")
        with self._fault_lock:
            self._overflow += int(buffers)

    def set_usb_connected(self, connected: bool, t_s: float | None = None) -> None:
        """The USB link goes (``connected`` False) or comes back from sim time ``t_s`` on (None: at every time).
        Every rx()/capture() whose window overlaps a time without USB raises :class:`UsbDisconnected` — after
        the timeline has moved over that window, so time passes while the device is gone — and drops the live
        buffer (the next one is created afresh)."""
        if t_s is None:
            self._usb = [(-np.inf, bool(connected))]
        else:
            self._usb = [x for x in self._usb if x[0] < t_s] + [(float(t_s), bool(connected))]
        if all(c for _, c in self._usb):
            self._usb = []

    def usb_connected(self, t_s: float) -> bool:
        """Whether the USB link is up at sim time ``t_s``."""
        state = True
        for t0, c in self._usb:
            if t0 <= t_s:
                state = c
        return state

    def _usb_down_during(self, t0: float, t1: float) -> bool:
        if not self._usb:
            return False
        if not self.usb_connected(t0):
            return True
        return any(not c and t0 <= ts < t1 for ts, c in self._usb)

    # ------------------------------------------------------------------ receive chain
    def _create_buffer(self) -> tuple[int, tuple[int, ...]]:
        n = self._rx_buffer_size
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n <= 0:
            raise _einval(f"rx_buffer_size must be a positive int, got {n!r}")
        if n > 16 * 1024 * 1024:
            raise OSError(errno.ENOMEM, f"Cannot allocate memory (rx_buffer_size {n})")
        return int(n), tuple(self._rx_enabled)

    def _analog_filter(self, fs_hz: float) -> AnalogLowpass | None:
        """The analog Butterworth (corner rx_rf_bandwidth/2), or None when it is flat over the sampled band."""
        corner = self._rf_bw / 2
        if corner >= 2.0 * fs_hz:
            return None  # far outside the sampled band: flat
        return AnalogLowpass(self.model.filter_order, float(corner))

    def _lowpass(self, n: int, fs_hz: float) -> np.ndarray | None:
        """Frequency response (n,) on the FFT grid of the analog Butterworth (corner rx_rf_bandwidth/2), or None."""
        key = (self._rf_bw, n, round(fs_hz, 3))
        if key not in self._sos_cache:
            filt = self._analog_filter(fs_hz)
            self._sos_cache[key] = None if filt is None else filt(np.fft.fftfreq(n, 1 / fs_hz)).astype(np.complex64)
            if len(self._sos_cache) > 16:
                self._sos_cache.pop(next(iter(self._sos_cache)))
        return self._sos_cache.get(key)

    def _agc_gain_for(self, ch: int, x: np.ndarray, mean_w: float) -> float:
        g0, g1 = gain_range_db(self._lo)
        if self._mode[ch] == "fast_attack":
            peak_w = float(np.max(x.real**2 + x.imag**2)) + 1e-30
            # 0 dBFS is a full-scale CW (power = peak power): put the peak at agc_peak_dbfs
            g = self.model.agc_peak_dbfs + self.model.full_scale_dbm - (10 * np.log10(peak_w) + 30)
        else:
            g = self.model.agc_target_dbfs + self.model.full_scale_dbm - (10 * np.log10(mean_w + 1e-30) + 30)
        return float(min(max(round(g), g0), g1))

    def _capture(self, with_complex: bool) -> tuple[np.ndarray, float, np.ndarray]:
        """capture(), and when ``with_complex`` the same values as complex128 (C, n) for rx()."""
        if self._buffer is None:
            self._buffer = self._create_buffer()
        n, chans = self._buffer
        fs_nom = self._sample_rate
        k = 1.0 + self.model.lo_ppm * 1e-6
        fs = fs_nom * k
        duration = n / fs_nom
        with self._fault_lock:
            lost, self._overflow = self._overflow, 0
        t0 = float(self.timeline.next_capture(duration, lost=lost) if lost else self.timeline.next_capture(duration))
        self.last_capture_start_s = t0
        if self._usb_down_during(t0, t0 + duration):
            self._buffer = None
            raise UsbDisconnected(f"the Pluto's USB link is down at sim time {t0:.3f} s")
        in_scene = getattr(self.scene, "supports_rx_filter", False)  # the scene applies the filter where it
        lead = 0 if in_scene else self._LEAD  # builds the signal (its frequency domain); otherwise we filter here
        if in_scene:
            x = self.scene.synthesise(t0, n, fs, self._lo * k, self.timeline.pose, reuse_buffer=True,
                                      rx_filter=self._analog_filter(fs))  # fmt: skip
        elif getattr(self.scene, "supports_reuse", False):
            x = self.scene.synthesise(t0 - lead / fs, n + lead, fs, self._lo * k, self.timeline.pose, reuse_buffer=True)
        else:
            x = self.scene.synthesise(t0 - lead / fs, n + lead, fs, self._lo * k, self.timeline.pose)
        x = np.asarray(x)
        if x.shape != (2, n + lead):
            raise RuntimeError(f"scene.synthesise returned shape {x.shape}, expected (2, {n + lead})")
        n_fft = scipy.fft.next_fast_len(n + lead + 32)  # zero-padded: the filter's tail falls in the padding
        h = None if in_scene else self._lowpass(n_fft, fs)
        rows = list(chans)
        if h is not None:
            y = scipy.fft.ifft(scipy.fft.fft(x[rows], n_fft, axis=-1) * h, axis=-1)[:, lead : n + lead]
            y = y.astype(np.complex64)
        elif rows == [0, 1]:
            y = np.asarray(x, np.complex64)
        else:
            y = np.asarray(x[rows], np.complex64)
        scale = np.empty(len(rows), np.float32)
        for i, ch in enumerate(rows):
            yc = y[i]
            mean_w = float(np.vdot(yc, yc).real) / n
            self.last_input_power_dbm[ch] = 10 * np.log10(mean_w + 1e-30) + 30
            if self._mode[ch] != "manual":
                self._agc_gain[ch] = self._agc_gain_for(ch, yc, mean_w)
            # amplitude 2048 ↔ CW power of (full_scale_dbm − gain) dBm
            scale[i] = FULL_SCALE / np.sqrt(10 ** ((self.model.full_scale_dbm - self._rx_gain(ch) - 30) / 10))
        # per channel (compiled, one pass): gain and DC offset in float32, 12-bit clip, rounding
        out = np.empty((len(rows), n, 2), np.int16)
        cplx = np.empty((len(rows), n if with_complex else 0), np.complex128)
        lo, hi = np.float32(-FULL_SCALE), np.float32(FULL_SCALE - 1)
        for i, ch in enumerate(rows):
            dc = np.complex64(self._dc[ch])
            _k.quantise(y[i].view(np.float32), scale[i], dc.real, dc.imag, lo, hi, out[i].reshape(-1),
                        cplx[i].view(np.float64))  # fmt: skip
        return out, t0, cplx

    def warm_up(self, n_samples: int = 4096) -> None:
        """Load (or compile) every kernel a capture runs, before the first client asks: a short capture of a copy
        of the scene at the current sample rate, with the UAV at the origin, converted to 12-bit values and thrown
        away. The scene, the timeline and every generator of this Pluto are untouched, so a run's bytes are the
        same with or without it; in real time it keeps the first capture's numba cache load (~0.1 s, holding the
        interpreter lock; seconds on a cold cache) off the clock."""
        import copy

        scene = copy.deepcopy(self.scene)
        fs = float(self._sample_rate)
        pose = UavPose()
        if getattr(scene, "supports_rx_filter", False):
            x = scene.synthesise(0.0, n_samples, fs, float(self._lo), lambda t: pose,
                                 rx_filter=self._analog_filter(fs))  # fmt: skip
        else:
            x = scene.synthesise(0.0, n_samples, fs, float(self._lo), lambda t: pose)
        y = np.ascontiguousarray(np.asarray(x)[0, :n_samples], np.complex64)
        out = np.empty(n_samples * 2, np.int16)
        cplx = np.empty(n_samples, np.complex128)
        _k.quantise(y.view(np.float32), np.float32(1.0), np.float32(0), np.float32(0), np.float32(-FULL_SCALE),
                    np.float32(FULL_SCALE - 1), out, cplx.view(np.float64))  # fmt: skip

    def capture(self) -> tuple[np.ndarray, float]:
        """One buffer of raw samples: int16 array (len(enabled), n, 2) of I/Q values −2048…2047, and t_start_s."""
        raw, t0, _ = self._capture(False)
        return raw, t0

    def rx(self):
        """Receive one buffer per enabled channel: complex arrays of 12-bit sample values (list, or one array)."""
        _, _, c = self._capture(True)  # complex128 like pyadi-iio, written with the int16 values in one pass
        data = list(c)
        return data[0] if len(data) == 1 else data

    def __repr__(self) -> str:
        return (
            f"VirtualPluto(rx_lo={self._lo} Hz, sample_rate={self._sample_rate} S/s, rf_bw={self._rf_bw} Hz, "
            f"gain modes={self._mode}, buffer={self._rx_buffer_size})"
        )
