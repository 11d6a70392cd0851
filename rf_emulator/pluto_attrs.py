"""The ad9361-phy attribute surface of the virtual Pluto as iiod serves it (``read_attr`` / ``write_attr`` /
``read_dev_attr`` / ``write_dev_attr`` / ``attr_table``): what ``iio_attr`` and pyadi-iio read and write,
formatted and checked as the Linux driver does. A mixin of :class:`rf_emulator.pluto.VirtualPluto`, whose
state (``_sample_rate``, ``_lo``, ``_mode``, …) it reads and writes."""

from __future__ import annotations

import errno

import numpy as np

from .ad9361 import (
    _RF_PORTS,
    GAIN_MODES,
    LO_MAX,
    LO_MIN,
    RF_BW_MAX,
    RF_BW_MIN,
    SAMPLE_RATE_MAX,
    SAMPLE_RATE_MIN_FIR,
    SAMPLE_RATE_MIN_NOFIR,
    _einval,
    _parse_float,
    _parse_int,
    gain_range_db,
)


class PlutoAttributes:
    """The driver's attributes of :class:`~rf_emulator.pluto.VirtualPluto` (mixin)."""

    # ------------------------------------------------------------------ device attributes (iiod view)
    def sampling_frequency_available(self) -> str:
        lo = SAMPLE_RATE_MIN_FIR if self._fir_enabled else SAMPLE_RATE_MIN_NOFIR
        return f"[{lo} 1 {SAMPLE_RATE_MAX}]"

    def hardwaregain_available(self) -> str:
        g0, g1 = gain_range_db(self._lo)
        return f"[{g0} 1 {g1}]"

    def _rx_gain(self, ch: int) -> float:
        return self._manual_gain[ch] if self._mode[ch] == "manual" else self._agc_gain[ch]

    def _rssi(self, ch: int) -> str:
        """RSSI as the driver prints it: dB below full scale of the last capture's mean power."""
        p = self.last_input_power_dbm[ch]
        if not np.isfinite(p):
            return "0.00 dB"
        return f"{max(0.0, self.model.full_scale_dbm - self._rx_gain(ch) - p):.2f} dB"

    def read_attr(self, channel: str, output: bool, attr: str) -> str:
        """Read an ad9361-phy channel attribute as the driver formats it (``KeyError`` if it does not exist)."""
        key = (channel, bool(output), attr)
        if key[:2] in (("voltage0", False), ("voltage1", False)):
            ch = int(channel[-1])
            table = {
                "hardwaregain": lambda: f"{self._rx_gain(ch):.6f} dB",
                "hardwaregain_available": self.hardwaregain_available,
                "gain_control_mode": lambda: self._mode[ch],
                "gain_control_mode_available": lambda: " ".join(GAIN_MODES),
                "rf_bandwidth": lambda: str(self._rf_bw),
                "rf_bandwidth_available": lambda: f"[{RF_BW_MIN} 1 {RF_BW_MAX}]",
                "sampling_frequency": lambda: str(self._sample_rate),
                "sampling_frequency_available": self.sampling_frequency_available,
                "rssi": lambda: self._rssi(ch),
                "rf_port_select": lambda: "A_BALANCED",
                "rf_port_select_available": lambda: _RF_PORTS,
            }
        elif key[:2] == ("voltage0", True):
            table = {
                "sampling_frequency": lambda: str(self._sample_rate),
                "sampling_frequency_available": self.sampling_frequency_available,
                "rf_bandwidth": lambda: str(self._tx_rf_bw),
                "rf_bandwidth_available": lambda: "[200000 1 40000000]",
                "hardwaregain": lambda: f"{self._tx_gain:.6f} dB",
                "hardwaregain_available": lambda: "[-89.750000 0.250000 0.000000]",
            }
        elif key[:2] in (("altvoltage0", True), ("altvoltage1", True)):
            rx = channel == "altvoltage0"
            table = {
                "frequency": lambda: str(self._lo if rx else self._tx_lo),
                "frequency_available": lambda: f"[{LO_MIN} 1 {LO_MAX}]",
                "powerdown": lambda: "0",
            }
        elif key[:2] == ("out", False):
            table = {"voltage_filter_fir_en": lambda: "1" if self._fir_enabled else "0"}
        else:
            raise KeyError(f"ad9361-phy has no channel {channel!r} (output={output})")
        if attr not in table:
            raise KeyError(f"ad9361-phy channel {channel!r} (output={output}) has no attribute {attr!r}")
        return table[attr]()

    def write_attr(self, channel: str, output: bool, attr: str, value: str) -> None:
        """Write an ad9361-phy channel attribute from its string form; ``OSError(EINVAL)`` where the driver refuses."""
        key = (channel, bool(output), attr)
        text = str(value).strip()
        if key[0] in ("voltage0", "voltage1") and not output:
            ch = int(channel[-1])
            if attr == "hardwaregain":
                g = _parse_float(text, attr)
                g0, g1 = gain_range_db(self._lo)
                if not g0 <= g <= g1:
                    raise _einval(f"hardwaregain {g} dB outside [{g0}, {g1}] dB at LO {self._lo} Hz")
                if self._mode[ch] == "manual":
                    self._manual_gain[ch] = float(round(g))
                return
            if attr == "gain_control_mode":
                if text not in GAIN_MODES:
                    raise _einval(f"gain_control_mode {text!r} not one of {' '.join(GAIN_MODES)}")
                self._mode[ch] = text
                return
            if attr == "rf_bandwidth":
                bw = _parse_int(text, attr)
                if not RF_BW_MIN <= bw <= RF_BW_MAX:
                    raise _einval(f"rf_bandwidth {bw} Hz outside [{RF_BW_MIN}, {RF_BW_MAX}] Hz")
                self._rf_bw = bw
                return
            if attr == "sampling_frequency":
                return self._write_rate(text)
            if attr == "rf_port_select":
                if text != "A_BALANCED":
                    raise _einval("the virtual Pluto has its antennas on port A_BALANCED only")
                return
        elif key[:2] == ("voltage0", True):
            if attr == "sampling_frequency":
                return self._write_rate(text)
            if attr == "rf_bandwidth":
                bw = _parse_int(text, attr)
                if not RF_BW_MIN <= bw <= 40_000_000:
                    raise _einval(f"TX rf_bandwidth {bw} Hz outside [{RF_BW_MIN}, 40000000] Hz")
                self._tx_rf_bw = bw
                return
            if attr == "hardwaregain":
                g = _parse_float(text, attr)
                if not -89.75 <= g <= 0:
                    raise _einval(f"TX hardwaregain {g} dB outside [-89.75, 0] dB")
                self._tx_gain = round(g * 4) / 4
                return
        elif key[:2] in (("altvoltage0", True), ("altvoltage1", True)):
            if attr == "frequency":
                f = _parse_int(text, attr)
                if not LO_MIN <= f <= LO_MAX:
                    raise _einval(f"LO frequency {f} Hz outside [{LO_MIN}, {LO_MAX}] Hz")
                if channel == "altvoltage0":
                    self._lo = f
                    g0, g1 = gain_range_db(f)  # the gain table changes with the band: clamp like the driver
                    self._manual_gain = [float(min(max(g, g0), g1)) for g in self._manual_gain]
                else:
                    self._tx_lo = f
                return
            if attr == "powerdown":
                if text not in ("0", "1"):
                    raise _einval(f"powerdown {text!r} not 0 or 1")
                return
        elif key[:2] == ("out", False) and attr == "voltage_filter_fir_en":
            if text not in ("0", "1"):
                raise _einval(f"voltage_filter_fir_en {text!r} not 0 or 1")
            self._fir_enabled = text == "1"
            if not self._fir_enabled and self._sample_rate < SAMPLE_RATE_MIN_NOFIR:
                raise _einval("FIR cannot be disabled below 2.083 MS/s")
            return
        try:
            self.read_attr(channel, output, attr)
        except KeyError:
            raise
        raise OSError(errno.EACCES, f"Permission denied (ad9361-phy {channel} attribute {attr} is read-only)")

    def _write_rate(self, text: str) -> None:
        rate = _parse_int(text, "sampling_frequency")
        lo = SAMPLE_RATE_MIN_FIR if self._fir_enabled else SAMPLE_RATE_MIN_NOFIR
        if not lo <= rate <= SAMPLE_RATE_MAX:
            raise _einval(f"sampling_frequency {rate} Hz outside [{lo}, {SAMPLE_RATE_MAX}] Hz")
        self._sample_rate = rate

    def _path_rates(self, tx: bool) -> str:
        fs = self._sample_rate
        dec = 4 if self._fir_enabled and fs <= 20_000_000 else (2 if self._fir_enabled else 1)
        tf = fs * dec
        t1, t2 = tf * 2, tf * 4
        conv = t2 * 2 if tf < 20_000_000 else t2
        bbpll = conv * 8
        names = ("DAC", "T2", "T1", "TF", "TXSAMP") if tx else ("ADC", "R2", "R1", "RF", "RXSAMP")
        vals = (conv, t2, t1, tf, fs)
        return f"BBPLL:{bbpll} " + " ".join(f"{n}:{v}" for n, v in zip(names, vals))

    def read_dev_attr(self, attr: str) -> str:
        """Read an ad9361-phy device attribute (``KeyError`` if it does not exist)."""
        if attr == "filter_fir_config":
            return self._filter_fir_config or "FIR Rx: 0,0 Tx: 0,0"
        if attr == "rx_path_rates":
            return self._path_rates(tx=False)
        if attr == "tx_path_rates":
            return self._path_rates(tx=True)
        if attr == "ensm_mode":
            return "fdd"
        if attr == "ensm_mode_available":
            return "sleep wait alert fdd pinctrl pinctrl_fdd_indep"
        raise KeyError(f"ad9361-phy has no device attribute {attr!r}")

    def write_dev_attr(self, attr: str, value: str) -> None:
        """Write an ad9361-phy device attribute."""
        if attr == "filter_fir_config":
            if "RX" not in str(value) and "TX" not in str(value):
                raise _einval("filter_fir_config needs a FIR description with RX/TX lines")
            self._filter_fir_config = str(value)
            return
        if attr == "ensm_mode":
            if str(value).strip() not in self.read_dev_attr("ensm_mode_available").split():
                raise _einval(f"ensm_mode {value!r}")
            return
        self.read_dev_attr(attr)
        raise OSError(errno.EACCES, f"Permission denied (ad9361-phy attribute {attr} is read-only)")

    def attr_table(self) -> dict[str, tuple[str, str | None]]:
        """sysfs-style name → (value, available or None) for the main ad9361-phy attributes."""
        out: dict[str, tuple[str, str | None]] = {}
        rows = [
            ("in_voltage_sampling_frequency", "voltage0", False, "sampling_frequency"),
            ("in_voltage_rf_bandwidth", "voltage0", False, "rf_bandwidth"),
            ("in_voltage0_hardwaregain", "voltage0", False, "hardwaregain"),
            ("in_voltage1_hardwaregain", "voltage1", False, "hardwaregain"),
            ("in_voltage0_gain_control_mode", "voltage0", False, "gain_control_mode"),
            ("in_voltage1_gain_control_mode", "voltage1", False, "gain_control_mode"),
            ("out_altvoltage0_RX_LO_frequency", "altvoltage0", True, "frequency"),
            ("out_altvoltage1_TX_LO_frequency", "altvoltage1", True, "frequency"),
        ]
        for name, ch, out_, attr in rows:
            try:
                avail = self.read_attr(ch, out_, attr + "_available")
            except KeyError:
                avail = None
            out[name] = (self.read_attr(ch, out_, attr), avail)
        out["out_voltage_filter_fir_en"] = (self.read_attr("out", False, "voltage_filter_fir_en"), None)
        return out
