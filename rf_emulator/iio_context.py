"""The IIO context of a dual-RX ADALM-Pluto Rev C, as libiio sees it, bound to a virtual radio.

The model follows what a Pluto Rev C running firmware v0.3x in AD9361 mode (``mode=2r2t``, the
modification the paper's UAV uses, §VI-A "Testbed Configuration") reports through iiod: the
``ad9361-phy`` control device with its channel, device and debug attributes and their ``*_available``
ranges, the ``cf-ad9361-lpc`` capture core with four scan elements ``voltage0…voltage3`` (I1, Q1, I2, Q2)
in ``le:S12/16>>0``, the ``cf-ad9361-dds-core-lpc`` transmit core and the context attributes a Pluto
prints (``hw_model``, ``fw_version``, ``ad9361-phy,model``, ``local,kernel`` …).

Every receive attribute reads and writes through the device object (pyadi-iio's ``adi.ad9361``
interface: ``rx_lo``, ``sample_rate``, ``rx_rf_bandwidth``, ``gain_control_mode_chan0/1``,
``rx_hardwaregain_chan0/1``), so an attribute write over the network changes the emulated radio.
Where the device has its own attribute table (``VirtualPluto.read_attr``/``write_attr``), the ad9361-phy
attributes it models are served from it, so the server returns what the device returns; otherwise values
outside the AD9361's ranges are refused here with ``-EINVAL``, as the ad9361 driver refuses them, and a device
that raises is refused the same way (``OSError`` keeps its errno). Transmit-side attributes (TX LO,
attenuation, DDS tones) are kept here as plain state: the emulated world has no transmit path.

Channel order follows libiio's numbering (scan elements first, by index), so the bit of a channel in an
``OPEN`` mask is its position in :attr:`IioDevice.channels`.
"""

from __future__ import annotations

import errno
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any
from xml.sax.saxutils import quoteattr

# AD9361 ranges (AD9361 datasheet, Rev. F, Table 1; Linux ad9361 driver limits).
LO_RANGE_HZ = (70_000_000, 6_000_000_000)
RX_RF_BANDWIDTH_RANGE_HZ = (200_000, 56_000_000)
TX_RF_BANDWIDTH_RANGE_HZ = (200_000, 40_000_000)
SAMPLE_RATE_MAX_HZ = 61_440_000
SAMPLE_RATE_MIN_HZ = 2_083_333  # 25 MHz / 12 without the programmable FIR
SAMPLE_RATE_MIN_FIR_HZ = 520_833  # with the FIR decimating by 4
GAIN_MODES = ("manual", "fast_attack", "slow_attack", "hybrid")
TX_ATTENUATION_RANGE_DB = (-89.75, 0.0)


def rx_gain_range_db(lo_hz: float) -> tuple[int, int]:
    """Manual RX gain range (dB) of the AD9361 full gain table at LO ``lo_hz`` (ad9361 driver tables)."""
    if lo_hz <= 1_300_000_000:
        return (-1, 73)
    if lo_hz <= 4_000_000_000:
        return (-3, 71)
    return (-10, 62)


class IioError(Exception):
    """An attribute access refused with an errno, sent back to the client as ``-errno``."""

    def __init__(self, code: int, message: str = ""):
        super().__init__(message or errno.errorcode.get(code, str(code)))
        self.code = code


def _parse_int(text: str, what: str) -> int:
    try:
        return int(text.strip())
    except ValueError:
        raise IioError(errno.EINVAL, f"{what}: not an integer: {text!r}") from None


def _parse_float(text: str, what: str) -> float:
    token = text.strip().split(" ")[0] if text.strip() else ""
    try:
        value = float(token)
    except ValueError:
        raise IioError(errno.EINVAL, f"{what}: not a number: {text!r}") from None
    if not math.isfinite(value):
        raise IioError(errno.EINVAL, f"{what}: not finite: {text!r}")
    return value


def _check_range(value: float, lo: float, hi: float, what: str) -> None:
    if not lo <= value <= hi:
        raise IioError(errno.EINVAL, f"{what}: {value} outside [{lo}, {hi}]")


@dataclass
class IioAttr:
    """One attribute: its name, sysfs file name, and how it reads and writes (strings, as sysfs)."""

    name: str
    read: Callable[[], str]
    write: Callable[[str], None] | None = None
    filename: str | None = None

    def get(self) -> str:
        return self.read()

    def set(self, text: str) -> None:
        if self.write is None:
            raise IioError(errno.EACCES, f"{self.name} is read-only")
        self.write(text)


@dataclass
class IioChannel:
    id: str
    output: bool
    attrs: list[IioAttr] = field(default_factory=list)
    name: str | None = None
    scan_index: int | None = None
    scan_format: str | None = None

    def find_attr(self, name: str) -> IioAttr | None:
        return next((a for a in self.attrs if a.name == name), None)


@dataclass
class IioDevice:
    id: str
    name: str
    channels: list[IioChannel] = field(default_factory=list)
    attrs: list[IioAttr] = field(default_factory=list)
    debug_attrs: list[IioAttr] = field(default_factory=list)
    buffer_attrs: list[IioAttr] = field(default_factory=list)
    #: a device with its own sample source (``rf_emulator.array_device.ArraySource``: ``read(mask, samples)``)
    source: Any = None

    def find_channel(self, cid: str, output: bool) -> IioChannel | None:
        for c in self.channels:
            if c.output == output and (c.id == cid or (c.name is not None and c.name == cid)):
                return c
        return None

    @property
    def mask_words(self) -> int:
        """Number of 32-bit words of a channel mask (libiio: (nb_channels + 31) / 32)."""
        return (len(self.channels) + 31) // 32

    @property
    def scan_channels(self) -> list[IioChannel]:
        return [c for c in self.channels if c.scan_index is not None]


@dataclass
class IioContext:
    name: str
    description: str
    attrs: dict[str, str]
    devices: list[IioDevice]

    def find_device(self, key: str) -> IioDevice | None:
        for d in self.devices:
            if key in (d.id, d.name):
                return d
        return None

    def xml(self) -> str:
        """The context XML that ``PRINT`` sends (libiio 0.x DTD), with the attributes' current values."""
        out = ['<?xml version="1.0" encoding="utf-8"?>', _DTD]
        out.append(f"<context name={quoteattr(self.name)} description={quoteattr(self.description)} >")
        for k, v in self.attrs.items():
            out.append(f"<context-attribute name={quoteattr(k)} value={quoteattr(v)} />")
        for d in self.devices:
            out.append(f"<device id={quoteattr(d.id)} name={quoteattr(d.name)} >")
            for c in d.channels:
                name = f" name={quoteattr(c.name)}" if c.name else ""
                kind = "output" if c.output else "input"
                out.append(f"<channel id={quoteattr(c.id)}{name} type=\"{kind}\" >")
                if c.scan_index is not None:
                    out.append(f"<scan-element index=\"{c.scan_index}\" format=\"{c.scan_format}\" />")
                for a in c.attrs:
                    out.append(
                        f"<attribute name={quoteattr(a.name)} filename={quoteattr(a.filename or a.name)} "
                        f"value={quoteattr(_safe_read(a))} />"
                    )
                out.append("</channel>")
            for tag, attrs in (("attribute", d.attrs), ("debug-attribute", d.debug_attrs),
                               ("buffer-attribute", d.buffer_attrs)):
                for a in attrs:
                    out.append(f"<{tag} name={quoteattr(a.name)} value={quoteattr(_safe_read(a))} />")
            out.append("</device>")
        out.append("</context>")
        return "".join(out)


def _safe_read(a: IioAttr) -> str:
    try:
        return a.get()
    except IioError:
        return "ERROR"


_DTD = (
    "<!DOCTYPE context ["
    "<!ELEMENT context (device | context-attribute)*>"
    "<!ELEMENT context-attribute EMPTY>"
    "<!ELEMENT device (channel | attribute | debug-attribute | buffer-attribute)*>"
    "<!ELEMENT channel (scan-element?, attribute*)>"
    "<!ELEMENT attribute EMPTY>"
    "<!ELEMENT scan-element EMPTY>"
    "<!ELEMENT debug-attribute EMPTY>"
    "<!ELEMENT buffer-attribute EMPTY>"
    "<!ATTLIST context name CDATA #REQUIRED description CDATA #IMPLIED>"
    "<!ATTLIST context-attribute name CDATA #REQUIRED value CDATA #REQUIRED>"
    "<!ATTLIST device id CDATA #REQUIRED name CDATA #IMPLIED>"
    "<!ATTLIST channel id CDATA #REQUIRED type (input|output) #REQUIRED name CDATA #IMPLIED>"
    "<!ATTLIST scan-element index CDATA #REQUIRED format CDATA #REQUIRED scale CDATA #IMPLIED>"
    "<!ATTLIST attribute name CDATA #REQUIRED filename CDATA #IMPLIED value CDATA #IMPLIED>"
    "<!ATTLIST debug-attribute name CDATA #REQUIRED value CDATA #IMPLIED>"
    "<!ATTLIST buffer-attribute name CDATA #REQUIRED value CDATA #IMPLIED>"
    "]>"
)


class _Store:
    """Plain attribute state for what the emulated world does not model (TX side, calibration knobs)."""

    def __init__(self):
        self.values: dict[str, str] = {}

    def attr(self, name: str, initial: str, filename: str | None = None,
             check: Callable[[str], str] | None = None, key: str | None = None) -> IioAttr:
        key = key or filename or name
        self.values.setdefault(key, initial)

        def write(text: str) -> None:
            text = text.strip()
            self.values[key] = check(text) if check else text

        return IioAttr(name, lambda: self.values[key], write, filename)

    def ro(self, name: str, value: str, filename: str | None = None) -> IioAttr:
        return IioAttr(name, lambda: value, None, filename)


def _choice(options: tuple[str, ...], what: str) -> Callable[[str], str]:
    def check(text: str) -> str:
        if text not in options:
            raise IioError(errno.EINVAL, f"{what}: {text!r} not one of {' '.join(options)}")
        return text
    return check


def _int_in(lo: int, hi: int, what: str) -> Callable[[str], str]:
    def check(text: str) -> str:
        v = _parse_int(text, what)
        _check_range(v, lo, hi, what)
        return str(v)
    return check


def _bool01(what: str) -> Callable[[str], str]:
    return _int_in(0, 1, what)


def _device_call(fn: Callable[[], object]):
    """Call into the device, turning its refusals into errnos.

    ``OSError`` keeps its errno (the virtual Pluto raises ``OSError(EINVAL)`` as pylibiio does), ``KeyError`` (no
    such attribute) is ``-ENOENT``, ``ValueError`` and pyadi-iio's bare ``Exception`` for a wrong type are
    ``-EINVAL``.
    """
    try:
        return fn()
    except IioError:
        raise
    except OSError as exc:
        raise IioError(exc.errno or errno.EIO, str(exc)) from None
    except KeyError as exc:
        raise IioError(errno.ENOENT, str(exc)) from None
    except Exception as exc:  # noqa: BLE001 - ValueError, pyadi-iio's Exception("Value must be an int")
        raise IioError(errno.EINVAL, str(exc)) from None


def _bind_to_device_table(device, dev: IioDevice) -> None:
    """Serve ad9361-phy attributes from the device's own attribute table where it has one.

    ``rf_emulator.pluto.VirtualPluto`` formats and checks its attributes itself (``read_attr(channel, output,
    attr)``, ``write_attr(…, value)``, ``read_dev_attr``/``write_dev_attr``; ``KeyError`` for an attribute it does
    not model): those it knows are read and written there, so iiod returns exactly what the device returns; the
    others keep this module's implementation.
    """
    if callable(getattr(device, "read_attr", None)) and callable(getattr(device, "write_attr", None)):
        for chan in dev.channels:
            for i, a in enumerate(chan.attrs):
                try:
                    device.read_attr(chan.id, chan.output, a.name)
                except KeyError:
                    continue
                except Exception:  # noqa: BLE001 - it exists, even if it cannot be read right now
                    pass
                cid, out, name = chan.id, chan.output, a.name
                chan.attrs[i] = IioAttr(
                    name,
                    lambda cid=cid, out=out, name=name: str(_device_call(lambda: device.read_attr(cid, out, name))),
                    lambda text, cid=cid, out=out, name=name: _device_call(
                        lambda: device.write_attr(cid, out, name, text)),
                    a.filename)
    if callable(getattr(device, "read_dev_attr", None)) and callable(getattr(device, "write_dev_attr", None)):
        for i, a in enumerate(dev.attrs):
            try:
                device.read_dev_attr(a.name)
            except KeyError:
                continue
            except Exception:  # noqa: BLE001
                pass
            name = a.name
            dev.attrs[i] = IioAttr(
                name,
                lambda name=name: str(_device_call(lambda: device.read_dev_attr(name))),
                lambda text, name=name: _device_call(lambda: device.write_dev_attr(name, text)),
                a.filename)


class PlutoRadioState:
    """Receive-side attribute semantics on top of an ``adi.ad9361``-like device.

    Holds what the device interface does not: the programmable FIR state (``filter_fir_config``,
    ``voltage_filter_fir_en``), which sets the minimum sample rate and the clock-chain rates shown in
    ``rx_path_rates``/``tx_path_rates``.
    """

    def __init__(self, device):
        self.device = device
        self.fir_enabled = False
        self.fir_decimation = 1
        self.fir_taps = 0

    # --- the device's properties, as sysfs strings -------------------------------------------------
    def lo(self) -> str:
        return str(int(round(float(self.device.rx_lo))))

    def set_lo(self, text: str) -> None:
        v = _parse_int(text, "RX_LO frequency")
        _check_range(v, *LO_RANGE_HZ, "RX_LO frequency")
        _device_call(lambda: setattr(self.device, "rx_lo", v))

    def rate(self) -> str:
        return str(int(round(float(self.device.sample_rate))))

    def min_rate(self) -> int:
        return SAMPLE_RATE_MIN_FIR_HZ if self.fir_enabled and self.fir_decimation >= 4 else SAMPLE_RATE_MIN_HZ

    def set_rate(self, text: str) -> None:
        v = _parse_int(text, "sampling_frequency")
        _check_range(v, self.min_rate(), SAMPLE_RATE_MAX_HZ, "sampling_frequency")
        _device_call(lambda: setattr(self.device, "sample_rate", v))

    def bandwidth(self) -> str:
        return str(int(round(float(self.device.rx_rf_bandwidth))))

    def set_bandwidth(self, text: str) -> None:
        v = _parse_int(text, "rf_bandwidth")
        _check_range(v, *RX_RF_BANDWIDTH_RANGE_HZ, "rf_bandwidth")
        _device_call(lambda: setattr(self.device, "rx_rf_bandwidth", v))

    def gain_mode(self, ch: int) -> str:
        return str(getattr(self.device, f"gain_control_mode_chan{ch}"))

    def set_gain_mode(self, ch: int, text: str) -> None:
        _choice(GAIN_MODES, "gain_control_mode")(text.strip())
        _device_call(lambda: setattr(self.device, f"gain_control_mode_chan{ch}", text.strip()))

    def gain(self, ch: int) -> str:
        return f"{float(getattr(self.device, f'rx_hardwaregain_chan{ch}')):.6f} dB"

    def gain_available(self) -> str:
        lo, hi = rx_gain_range_db(float(self.device.rx_lo))
        return f"[{lo} 1 {hi}]"

    def set_gain(self, ch: int, text: str) -> None:
        v = _parse_float(text, "hardwaregain")
        _check_range(v, *rx_gain_range_db(float(self.device.rx_lo)), "hardwaregain")
        if self.gain_mode(ch) != "manual":
            return  # the ad9361 driver ignores a gain outside manual gain control (MGC) and reports success
        _device_call(lambda: setattr(self.device, f"rx_hardwaregain_chan{ch}", v))

    # --- FIR and clock chain ------------------------------------------------------------------------
    def fir_config(self) -> str:
        return f"FIR Rx: {self.fir_taps},{self.fir_decimation} Tx: {self.fir_taps},{self.fir_decimation}"

    def set_fir_config(self, text: str) -> None:
        """Parse an AD9361 FIR file (``RX 3 GAIN -6 DEC 4`` header, then ``tap,tap`` lines)."""
        dec, taps = 1, 0
        for line in text.replace("\0", "").splitlines():
            words = line.replace(",", " ").split()
            if not words:
                continue
            if words[0].upper() == "RX" and "DEC" in [w.upper() for w in words]:
                up = [w.upper() for w in words]
                dec = _parse_int(words[up.index("DEC") + 1], "filter_fir_config DEC")
            elif words[0].lstrip("-").isdigit():
                taps += 1
        if dec not in (1, 2, 4) or taps % 16 or not 0 < taps <= 128:
            raise IioError(errno.EINVAL, f"filter_fir_config: DEC {dec}, {taps} taps (need DEC 1/2/4, 16..128 taps)")
        self.fir_decimation, self.fir_taps = dec, taps

    def fir_en(self) -> str:
        return "1" if self.fir_enabled else "0"

    def set_fir_en(self, text: str) -> None:
        v = _parse_int(text, "voltage_filter_fir_en")
        if v not in (0, 1):
            raise IioError(errno.EINVAL, "voltage_filter_fir_en: 0 or 1")
        if v and self.fir_taps == 0:
            raise IioError(errno.EINVAL, "voltage_filter_fir_en: no FIR loaded (write filter_fir_config first)")
        self.fir_enabled = bool(v)

    def path_rates(self, tx: bool) -> str:
        """Clock chain (simplified AD9361 model): FIR, three half-band stages of 2, ADC = 2·DAC, BBPLL."""
        fs = int(round(float(self.device.sample_rate)))
        dec = self.fir_decimation if self.fir_enabled else 1
        f_fir = fs * dec
        stages = [f_fir * 2, f_fir * 4, f_fir * 8]
        adc = stages[-1] * 2 if stages[-1] * 2 <= 640_000_000 else stages[-1]
        bbpll = adc
        while bbpll < 715_000_000:
            bbpll *= 2
        if tx:
            return (f"BBPLL:{bbpll} DAC:{adc // 2} T2:{stages[1]} T1:{stages[0]} TF:{f_fir} TXSAMP:{fs}")
        return f"BBPLL:{bbpll} ADC:{adc} R2:{stages[1]} R1:{stages[0]} RF:{f_fir} RXSAMP:{fs}"


def pluto_context(device, uri: str = "ip:127.0.0.1", description: str | None = None) -> IioContext:
    """Build the dual-RX Pluto Rev C context bound to ``device`` (an ``adi.ad9361``-like object)."""
    st = PlutoRadioState(device)
    s = _Store()
    kernel = "5.15.0-lawn-hil-virtual-pluto"
    desc = description or f"Linux (none) {kernel} #1 SMP PREEMPT armv7l (lawn-hil virtual Pluto)"

    # ---------------- ad9361-phy ----------------
    def rx_chan(ch: int) -> IioChannel:
        return IioChannel(f"voltage{ch}", False, [
            s.attr("bb_dc_offset_tracking_en", "1", "in_voltage_bb_dc_offset_tracking_en", _bool01("bb_dc")),
            IioAttr("filter_fir_en", st.fir_en, st.set_fir_en, "in_voltage_filter_fir_en"),
            IioAttr("gain_control_mode", lambda: st.gain_mode(ch), lambda t: st.set_gain_mode(ch, t),
                    f"in_voltage{ch}_gain_control_mode"),
            s.ro("gain_control_mode_available", " ".join(GAIN_MODES), "in_voltage_gain_control_mode_available"),
            IioAttr("hardwaregain", lambda: st.gain(ch), lambda t: st.set_gain(ch, t), f"in_voltage{ch}_hardwaregain"),
            IioAttr("hardwaregain_available", st.gain_available, None, f"in_voltage{ch}_hardwaregain_available"),
            s.attr("quadrature_tracking_en", "1", "in_voltage_quadrature_tracking_en", _bool01("quad")),
            IioAttr("rf_bandwidth", st.bandwidth, st.set_bandwidth, "in_voltage_rf_bandwidth"),
            s.ro("rf_bandwidth_available", "[{} 1 {}]".format(*RX_RF_BANDWIDTH_RANGE_HZ),
                 "in_voltage_rf_bandwidth_available"),
            s.attr("rf_dc_offset_tracking_en", "1", "in_voltage_rf_dc_offset_tracking_en", _bool01("rf_dc")),
            s.attr("rf_port_select", "A_BALANCED", f"in_voltage{ch}_rf_port_select",
                   _choice(RX_PORTS, "rf_port_select")),
            s.ro("rf_port_select_available", " ".join(RX_PORTS), "in_voltage_rf_port_select_available"),
            IioAttr("rssi", _no_rssi, None, f"in_voltage{ch}_rssi"),
            IioAttr("sampling_frequency", st.rate, st.set_rate, "in_voltage_sampling_frequency"),
            IioAttr("sampling_frequency_available", lambda: f"[{st.min_rate()} 1 {SAMPLE_RATE_MAX_HZ}]", None,
                    "in_voltage_sampling_frequency_available"),
        ])

    def tx_chan(ch: int) -> IioChannel:
        return IioChannel(f"voltage{ch}", True, [
            IioAttr("filter_fir_en", st.fir_en, st.set_fir_en, "out_voltage_filter_fir_en"),
            s.attr("hardwaregain", "-10.000000 dB", f"out_voltage{ch}_hardwaregain", _tx_atten),
            s.ro("hardwaregain_available", "[-89.750000 0.250000 0.000000]", f"out_voltage{ch}_hardwaregain_available"),
            s.attr("rf_bandwidth", "18000000", "out_voltage_rf_bandwidth",
                   _int_in(*TX_RF_BANDWIDTH_RANGE_HZ, "rf_bandwidth")),
            s.ro("rf_bandwidth_available", "[{} 1 {}]".format(*TX_RF_BANDWIDTH_RANGE_HZ),
                 "out_voltage_rf_bandwidth_available"),
            s.attr("rf_port_select", "A", f"out_voltage{ch}_rf_port_select", _choice(("A", "B"), "rf_port_select")),
            s.ro("rf_port_select_available", "A B", "out_voltage_rf_port_select_available"),
            IioAttr("sampling_frequency", st.rate, st.set_rate, "out_voltage_sampling_frequency"),
            IioAttr("sampling_frequency_available", lambda: f"[{st.min_rate()} 1 {SAMPLE_RATE_MAX_HZ}]", None,
                    "out_voltage_sampling_frequency_available"),
        ])

    def aux_dac(ch: int) -> IioChannel:
        return IioChannel(f"voltage{ch}", True, [
            s.attr("raw", "306", f"out_voltage{ch}_raw", _int_in(0, 1023, "aux DAC raw")),
            s.ro("scale", "1.000000", f"out_voltage{ch}_scale"),
        ])

    def lo_chan(cid: str, name: str, rx: bool) -> IioChannel:
        pre = f"out_{cid}_{name}"
        if rx:
            freq = IioAttr("frequency", st.lo, st.set_lo, f"{pre}_frequency")
        else:
            freq = s.attr("frequency", "2450000000", f"{pre}_frequency", _int_in(*LO_RANGE_HZ, "TX_LO frequency"))
        return IioChannel(cid, True, [
            s.attr("external", "0", f"{pre}_external", _bool01("external")),
            s.attr("fastlock_load", "0", f"{pre}_fastlock_load", _int_in(0, 15, "fastlock_load")),
            s.attr("fastlock_store", "0", f"{pre}_fastlock_store", _int_in(0, 15, "fastlock_store")),
            freq,
            s.ro("frequency_available", "[{} 1 {}]".format(*LO_RANGE_HZ), f"{pre}_frequency_available"),
            s.attr("powerdown", "0", f"{pre}_powerdown", _bool01("powerdown")),
        ], name=name)

    phy = IioDevice("iio:device0", "ad9361-phy", channels=[
        lo_chan("altvoltage1", "TX_LO", rx=False),
        rx_chan(0),
        tx_chan(0),
        rx_chan(1),
        tx_chan(1),
        aux_dac(2),
        aux_dac(3),
        lo_chan("altvoltage0", "RX_LO", rx=True),
        IioChannel("temp0", False, [s.ro("input", "36842", "in_temp0_input")]),
        IioChannel("out", False, [IioAttr("voltage_filter_fir_en", st.fir_en, st.set_fir_en,
                                          "in_out_voltage_filter_fir_en")]),
    ], attrs=[
        s.attr("calib_mode", "auto", check=_choice(CALIB_MODES, "calib_mode")),
        s.ro("calib_mode_available", " ".join(CALIB_MODES)),
        s.attr("ensm_mode", "fdd", check=_choice(ENSM_MODES, "ensm_mode")),
        s.ro("ensm_mode_available", " ".join(ENSM_MODES)),
        IioAttr("filter_fir_config", st.fir_config, st.set_fir_config),
        IioAttr("rx_path_rates", lambda: st.path_rates(tx=False)),
        s.attr("trx_rate_governor", "nominal", check=_choice(("nominal", "highest_osr"), "trx_rate_governor")),
        s.ro("trx_rate_governor_available", "nominal highest_osr"),
        IioAttr("tx_path_rates", lambda: st.path_rates(tx=True)),
        s.attr("xo_correction", "40000000", check=_int_in(39_992_000, 40_008_000, "xo_correction")),
        s.ro("xo_correction_available", "[39992000 1 40008000]"),
    ], debug_attrs=[
        s.attr("loopback", "0", key="phy.loopback", check=_int_in(0, 2, "loopback")),
        s.attr("initialize", "0", key="phy.initialize", check=_bool01("initialize")),
        s.attr("bist_tone", "0", key="phy.bist_tone"),
        s.attr("bist_prbs", "0", key="phy.bist_prbs"),
        s.ro("adi,2rx-2tx-mode-enable", "1"),
        s.ro("adi,frequency-division-duplex-mode-enable", "1"),
        IioAttr("adi,rf-rx-bandwidth-hz", st.bandwidth),
        s.attr("direct_reg_access", "0x0", key="phy.direct_reg_access"),
    ])

    _bind_to_device_table(device, phy)
    # in_voltage_filter_fir_en / out_voltage_filter_fir_en follow the combined in_out_voltage_filter_fir_en
    fir = phy.find_channel("out", False).find_attr("voltage_filter_fir_en")
    for chan in phy.channels:
        for i, a in enumerate(chan.attrs):
            if a.name == "filter_fir_en":
                chan.attrs[i] = IioAttr(a.name, fir.read, fir.write, a.filename)

    # ---------------- cf-ad9361-dds-core-lpc (TX DMA and DDS) ----------------
    def dds_data(ch: int) -> IioChannel:
        return IioChannel(f"voltage{ch}", True, [
            s.attr("calibphase", "0.000000", f"out_voltage{ch}_calibphase"),
            s.attr("calibscale", "1.000000", f"out_voltage{ch}_calibscale"),
            IioAttr("sampling_frequency", st.rate, None, "out_voltage_sampling_frequency"),
        ], scan_index=ch, scan_format="le:S16/16>>0")

    dds_names = ["TX1_I_F1", "TX1_I_F2", "TX1_Q_F1", "TX1_Q_F2", "TX2_I_F1", "TX2_I_F2", "TX2_Q_F1", "TX2_Q_F2"]

    def dds_tone(i: int) -> IioChannel:
        pre = f"out_altvoltage{i}_{dds_names[i]}"
        return IioChannel(f"altvoltage{i}", True, [
            s.attr("frequency", "9279985", f"{pre}_frequency", _int_in(0, SAMPLE_RATE_MAX_HZ // 2, "DDS frequency")),
            s.attr("phase", "90000" if "_I_" in dds_names[i] else "0", f"{pre}_phase", _int_in(0, 360000, "phase")),
            s.attr("raw", "1", f"{pre}_raw", _bool01("DDS raw")),
            IioAttr("sampling_frequency", st.rate, None, "out_altvoltage_sampling_frequency"),
            s.attr("scale", "0.000000", f"{pre}_scale"),
        ], name=dds_names[i])

    dds = IioDevice("iio:device2", "cf-ad9361-dds-core-lpc",
                    channels=[dds_data(i) for i in range(4)] + [dds_tone(i) for i in range(8)],
                    debug_attrs=[s.attr("direct_reg_access", "0x90162", key="dds.direct_reg_access")],
                    buffer_attrs=_buffer_attrs(s, "dds"))

    # ---------------- cf-ad9361-lpc (RX DMA) ----------------
    def adc_data(ch: int) -> IioChannel:
        return IioChannel(f"voltage{ch}", False, [
            s.attr("calibbias", "0", f"in_voltage{ch}_calibbias", _int_in(-2048, 2047, "calibbias")),
            s.attr("calibphase", "0.000000", f"in_voltage{ch}_calibphase"),
            s.attr("calibscale", "1.000000", f"in_voltage{ch}_calibscale"),
            IioAttr("sampling_frequency", st.rate, None, "in_voltage_sampling_frequency"),
        ], scan_index=ch, scan_format="le:S12/16>>0")

    adc = IioDevice("iio:device3", "cf-ad9361-lpc",
                    channels=[adc_data(i) for i in range(4)],
                    debug_attrs=[s.attr("direct_reg_access", "0x0", key="adc.direct_reg_access")],
                    buffer_attrs=_buffer_attrs(s, "adc"))

    attrs = {
        "hw_model": "Analog Devices PlutoSDR Rev.C (Z7010-AD9363A)",
        "hw_model_variant": "0",
        "hw_serial": "104473lawnhil0000000000000000000000",
        "fw_version": "v0.38",
        "ad9361-phy,xo_correction": "40000000",
        "ad9361-phy,model": "ad9361",
        "local,kernel": kernel,
        "uri": uri,
        "ip,ip-addr": uri.split(":")[1] if uri.startswith("ip:") else "127.0.0.1",
    }
    return IioContext("local", desc, attrs, [phy, dds, adc])  # iiod sends its local context


RX_PORTS = ("A_BALANCED", "B_BALANCED", "C_BALANCED", "A_N", "A_P", "B_N", "B_P", "C_N", "C_P",
            "TX_MONITOR1", "TX_MONITOR2", "TX_MONITOR1_2")
CALIB_MODES = ("auto", "manual", "manual_tx_quad", "tx_quad", "rf_dc_offs", "rssi_gain_step")
ENSM_MODES = ("sleep", "wait", "alert", "fdd", "pinctrl", "pinctrl_fdd_indep")


def _no_rssi() -> str:
    raise IioError(errno.ENODEV, "this device does not report RSSI")


def _tx_atten(text: str) -> str:
    v = _parse_float(text, "TX hardwaregain")
    _check_range(v, *TX_ATTENUATION_RANGE_DB, "TX hardwaregain")
    return f"{round(v * 4) / 4:.6f} dB"


def _buffer_attrs(s: _Store, key: str) -> list[IioAttr]:
    return [
        s.ro("data_available", "0"),
        s.ro("length_align_bytes", "8"),
        s.attr("watermark", "2048", key=f"{key}.watermark", check=_int_in(1, 1 << 24, "watermark")),
    ]
