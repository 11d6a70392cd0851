"""The AD9361 receive model and VirtualPluto's pyadi-iio interface (rf_emulator.pluto)."""

from __future__ import annotations

import errno

import numpy as np
import pytest

from rf_emulator.pluto import Ad9361RxModel, StandaloneTimeline, VirtualPluto, gain_range_db
from rf_emulator.pose import UavPose


class ToneScene:
    """A CW tone of known power (dBm) and offset at both antenna ports; records what it was asked."""

    def __init__(self, power_dbm=(-60.0, -66.0), offset_hz=100e3):
        self.power_dbm = power_dbm
        self.offset_hz = offset_hz
        self.calls = []

    def synthesise(self, t0_s, n_samples, sample_rate, lo_hz, pose_fn):
        self.calls.append((t0_s, n_samples, sample_rate, lo_hz, pose_fn(t0_s)))
        t = t0_s + np.arange(n_samples) / sample_rate
        amp = np.sqrt(10 ** ((np.asarray(self.power_dbm) - 30) / 10))[:, None]
        return amp * np.exp(2j * np.pi * self.offset_hz * t)[None, :]


def test_manual_gain_sets_the_level_against_full_scale():
    scene = ToneScene()
    sdr = VirtualPluto(scene, model=Ad9361RxModel(dc_offset_lsb=0.0))
    sdr.gain_control_mode_chan0 = "manual"
    sdr.gain_control_mode_chan1 = "manual"
    sdr.rx_hardwaregain_chan0 = 40
    sdr.rx_hardwaregain_chan1 = 50
    sdr.rx_buffer_size = 4096
    a, b = sdr.rx()
    assert a.dtype == np.complex128 and a.shape == (4096,)
    # -60 dBm + 40 dB = -20 dBFS -> amplitude 2048 * 0.1; -66 + 50 = -16 dBFS
    assert np.mean(np.abs(a)) == pytest.approx(204.8, rel=0.01)
    assert np.mean(np.abs(b)) == pytest.approx(2048 * 10 ** (-16 / 20), rel=0.01)
    assert np.all(a.real == np.round(a.real))


def test_clipping_at_12_bits():
    sdr = VirtualPluto(ToneScene(power_dbm=(-20.0, -20.0)))
    sdr.gain_control_mode_chan0 = "manual"
    sdr.rx_hardwaregain_chan0 = 60  # 40 dB over full scale
    a, _ = sdr.rx()
    assert a.real.max() == 2047 and a.real.min() == -2048
    assert a.imag.max() == 2047 and a.imag.min() == -2048


def test_slow_attack_agc_brings_the_mean_level_to_target_and_reports_its_gain():
    sdr = VirtualPluto(ToneScene(power_dbm=(-70.0, -80.0)), model=Ad9361RxModel(dc_offset_lsb=0.0))
    assert sdr.gain_control_mode_chan0 == "slow_attack"
    sdr.rx_hardwaregain_chan0 = 10  # ignored unless manual, as on the device
    a, b = sdr.rx()
    assert sdr.rx_hardwaregain_chan0 == 58  # -12 dBFS target: 0 - 12 + 70
    assert sdr.rx_hardwaregain_chan1 == 68
    p = 10 * np.log10(np.mean(np.abs(a) ** 2) / 2048**2)
    assert p == pytest.approx(-12.0, abs=0.6)


def test_lo_ppm_error_shifts_the_band_asked_of_the_scene():
    scene = ToneScene()
    sdr = VirtualPluto(scene, model=Ad9361RxModel(lo_ppm=10.0), rx_lo=866_000_000)
    sdr.rx()
    _, _, fs, lo, _ = scene.calls[-1]
    assert lo == pytest.approx(866e6 * (1 + 10e-6))
    assert fs == pytest.approx(3.84e6 * (1 + 10e-6))


def test_analog_filter_attenuates_outside_its_bandwidth():
    inband = VirtualPluto(ToneScene(power_dbm=(-60, -60), offset_hz=200e3), rx_rf_bandwidth=1_000_000)
    outband = VirtualPluto(ToneScene(power_dbm=(-60, -60), offset_hz=1.5e6), rx_rf_bandwidth=1_000_000)
    for s in (inband, outband):
        s.gain_control_mode_chan0 = "manual"
        s.rx_hardwaregain_chan0 = 50
        s.rx_buffer_size = 8192
    p_in = np.mean(np.abs(inband.rx()[0]) ** 2)
    p_out = np.mean(np.abs(outband.rx()[0]) ** 2)
    # 3rd-order Butterworth with a 500 kHz corner: ~ -28.6 dB at 1.5 MHz
    assert 10 * np.log10(p_out / p_in) == pytest.approx(-10 * np.log10(1 + 3.0**6), abs=1.5)


def test_buffers_follow_the_timeline_and_samples_between_calls_are_lost():
    scene = ToneScene()
    pose = UavPose(position_enu=[1.0, 2.0, 30.0])
    sdr = VirtualPluto(scene, timeline=StandaloneTimeline(interval_s=1.0, pose=pose))
    sdr.rx_buffer_size = 3840
    sdr.rx()
    sdr.rx()
    starts = [c[0] for c in scene.calls]
    lead = VirtualPluto._LEAD / (3.84e6)
    assert starts[1] - starts[0] == pytest.approx(1.0)
    assert starts[0] == pytest.approx(-lead)
    assert sdr.last_capture_start_s == pytest.approx(1.0)
    assert np.allclose(scene.calls[0][4].position_enu, [1, 2, 30])
    cont = VirtualPluto(ToneScene(), timeline=StandaloneTimeline(interval_s=0.0))
    cont.rx_buffer_size = 3840
    cont.rx()
    cont.rx()
    assert cont.last_capture_start_s == pytest.approx(1e-3)


def test_buffer_size_and_channels_apply_at_the_next_buffer_like_pyadi():
    sdr = VirtualPluto(ToneScene())
    sdr.rx_buffer_size = 1000
    assert len(sdr.rx()[0]) == 1000
    sdr.rx_buffer_size = 2000
    sdr.rx_enabled_channels = [1]
    assert len(sdr.rx()[0]) == 1000  # the live buffer keeps its size until destroyed
    sdr.rx_destroy_buffer()
    single = sdr.rx()
    assert isinstance(single, np.ndarray) and single.shape == (2000,)


def test_out_of_range_writes_are_refused_like_the_device():
    sdr = VirtualPluto(ToneScene())
    with pytest.raises(ValueError):
        sdr.sample_rate = 400_000
    with pytest.raises(OSError) as e:
        sdr.sample_rate = 70_000_000
    assert e.value.errno == errno.EINVAL
    with pytest.raises(OSError):
        sdr.rx_lo = 60_000_000
    with pytest.raises(Exception, match="must be an int"):
        sdr.rx_lo = 2.4e9
    with pytest.raises(OSError):
        sdr.rx_rf_bandwidth = 100_000
    with pytest.raises(OSError):
        sdr.gain_control_mode_chan1 = "turbo"
    sdr.gain_control_mode_chan0 = "manual"
    with pytest.raises(OSError):
        sdr.rx_hardwaregain_chan0 = 90
    with pytest.raises(Exception, match="exceeds"):
        sdr.rx_enabled_channels = [0, 2]
    sdr.rx_buffer_size = 0
    with pytest.raises(OSError):
        sdr.rx()
    # nothing changed by the refused writes
    assert sdr.sample_rate == 3_840_000 and sdr.rx_lo == 2_400_000_000 and sdr.gain_control_mode_chan1 == "slow_attack"


def test_attribute_table_for_the_iiod_server():
    sdr = VirtualPluto(ToneScene(), rx_lo=866_000_000)
    table = sdr.attr_table()
    assert table["out_altvoltage0_RX_LO_frequency"] == ("866000000", "[70000000 1 6000000000]")
    assert table["in_voltage_sampling_frequency"] == ("3840000", "[520833 1 61440000]")
    g0, g1 = gain_range_db(866e6)
    assert table["in_voltage0_hardwaregain"][1] == f"[{g0} 1 {g1}]"
    sdr.write_attr("voltage1", False, "gain_control_mode", "manual")
    sdr.write_attr("voltage1", False, "hardwaregain", "33.000000 dB")
    assert sdr.read_attr("voltage1", False, "hardwaregain") == "33.000000 dB"
    assert sdr.rx_hardwaregain_chan1 == 33
    with pytest.raises(KeyError):
        sdr.read_attr("voltage7", False, "hardwaregain")
    with pytest.raises(OSError) as e:
        sdr.write_attr("voltage0", False, "sampling_frequency", "fast")
    assert e.value.errno == errno.EINVAL
    assert sdr.read_dev_attr("tx_path_rates").split(" ")[5].startswith("TXSAMP:3840000")
