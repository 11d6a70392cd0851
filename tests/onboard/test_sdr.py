"""onboard.sdr: the SDR port opens an injected object, an ip: URI, or a recorded flight.mcap."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.log import FlightLog
from onboard.sdr import RecordedSdr, ReplayMismatch, SdrConfig, configure, open_sdr, sdr_settings


class Radio:
    """Minimal adi.ad9361-like object (what the harness injects in-process)."""

    def __init__(self):
        self.sample_rate = 1_000_000
        self.rx_lo = 2_400_000_000
        self.rx_rf_bandwidth = 1_000_000
        self.gain_control_mode_chan0 = "slow_attack"
        self.gain_control_mode_chan1 = "slow_attack"
        self.rx_hardwaregain_chan0 = 10.0
        self.rx_hardwaregain_chan1 = 10.0
        self.rx_enabled_channels = [0]
        self.rx_buffer_size = 16
        self.writes = []

    def __setattr__(self, k, v):
        if "writes" in self.__dict__:
            self.writes.append(k)
        object.__setattr__(self, k, v)


def test_injected_object_is_returned_as_is():
    r = Radio()
    assert open_sdr(r) is r


def test_unknown_source_names_the_accepted_forms():
    with pytest.raises(ValueError, match=r"'usb:1\.2\.3'.*ip:HOST.*mcap:PATH"):
        open_sdr("usb:1.2.3")


def test_configure_applies_rate_before_lo_and_mode_before_gain():
    r = Radio()
    configure(r, SdrConfig())
    assert (r.sample_rate, r.rx_lo, r.rx_rf_bandwidth) == (3_840_000, 866_000_000, 3_840_000)
    assert r.gain_control_mode_chan1 == "manual" and r.rx_hardwaregain_chan1 == 50.0
    assert r.rx_enabled_channels == [0, 1] and r.rx_buffer_size == 38_400
    w = r.writes
    assert w.index("sample_rate") < w.index("rx_lo")
    assert w.index("gain_control_mode_chan0") < w.index("rx_hardwaregain_chan0")
    s = sdr_settings(r)
    assert s["gain_control_modes"] == ["manual", "manual"] and s["hardware_gains"] == [50.0, 50.0]


@pytest.mark.parametrize("field,value", [("rx_lo", 10e6), ("sample_rate", 100e3), ("rx_rf_bandwidth", 60e6),
                                         ("gain_control_mode", "auto"), ("rx_hardwaregain", 80.0),
                                         ("rx_enabled_channels", (2,)), ("rx_buffer_size", 0)])
def test_config_range_checks(field, value):
    with pytest.raises(ValueError, match=f"SdrConfig.{field}"):
        SdrConfig(**{field: value})


def _record(path, n_buffers=3, n=64, seed=3):
    rng = np.random.default_rng(seed)
    r = Radio()
    configure(r, SdrConfig(rx_buffer_size=n))
    written = []
    with FlightLog(path) as log:
        for seq in range(n_buffers):
            bufs = [rng.integers(-2048, 2048, n) + 1j * rng.integers(-2048, 2048, n) for _ in range(2)]
            t = 0.25 * seq + 0.01
            log.iq(bufs, {"capture_time": t, "seq": seq, **sdr_settings(r)}, t=t)
            written.append((t, bufs))
    return written


def test_recorded_flight_replays_buffers_times_and_settings(tmp_path):
    path = tmp_path / "flight.mcap"
    written = _record(path)
    for source in (f"mcap:{path}", str(path)):
        sdr = open_sdr(source)
        assert isinstance(sdr, RecordedSdr)
        configure(sdr, SdrConfig(rx_buffer_size=64))  # the settings it was recorded with: accepted
        assert sdr.rx_lo == 866_000_000 and sdr.sample_rate == 3_840_000
        assert sdr.gain_control_mode_chan0 == "manual" and sdr.rx_hardwaregain_chan1 == 50.0
        for t, bufs in written:
            got = sdr.rx()
            assert sdr.capture_time == pytest.approx(t)
            assert len(got) == 2 and all(np.array_equal(g, b) for g, b in zip(got, bufs))
        with pytest.raises(EOFError, match="after 3 buffers"):
            sdr.rx()


def test_replay_refuses_other_settings(tmp_path):
    path = tmp_path / "flight.mcap"
    _record(path)
    sdr = open_sdr(path.as_posix())
    with pytest.raises(ReplayMismatch, match="rx_lo=866000000.0, the flight software asks 900000000"):
        sdr.rx_lo = 900_000_000
    with pytest.raises(ReplayMismatch, match="rx_lo"):
        sdr.rx()  # still asked: no buffer of this recording is at that LO
    sdr = RecordedSdr(path)
    with pytest.raises(ReplayMismatch, match="64 samples per buffer"):
        sdr.rx_buffer_size = 128
    sdr = RecordedSdr(path)
    sdr.gain_control_mode_chan0 = "manual"
    with pytest.raises(ReplayMismatch, match="rx_hardwaregain_chan0=50.0"):
        sdr.rx_hardwaregain_chan0 = 20
    assert not issubclass(ReplayMismatch, ValueError | OSError)  # the flight loop must not take it for a lost buffer


def test_replay_one_channel_returns_one_array(tmp_path):
    path = tmp_path / "flight.mcap"
    written = _record(path, n_buffers=1)
    sdr = RecordedSdr(path)
    sdr.rx_enabled_channels = [1]
    x = sdr.rx()
    assert isinstance(x, np.ndarray) and np.array_equal(x, written[0][1][1])
    with pytest.raises(ReplayMismatch):
        sdr.rx_enabled_channels = [2]


def test_missing_or_empty_recording(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.mcap"):
        open_sdr(str(tmp_path / "nope.mcap"))
    empty = tmp_path / "empty.mcap"
    with FlightLog(empty) as log:
        log.log("no radio today")
    with pytest.raises(ValueError, match="no /sdr/iq buffers"):
        open_sdr(str(empty))
