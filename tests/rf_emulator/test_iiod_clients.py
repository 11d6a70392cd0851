"""The real clients against the iiod server over the real VirtualPluto: libiio 0.24's tools, pyadi-iio, onboard.sdr.

Every served device has an in-process twin built from the same seeds: in lockstep the bytes that arrive over the
network must be the twin's, bit for bit.
"""

from __future__ import annotations

import gc
import re
import shutil
import subprocess
import threading
import time

import numpy as np
import pytest

from onboard.sdr import SdrConfig, configure, open_sdr
from rf_emulator.iiod import IiodServer
from rf_emulator.pluto import StandaloneTimeline, VirtualPluto

pytestmark = pytest.mark.external

K_T0 = 1.380649e-23 * 290.0


class TwoToneScene:
    """Two CW emitters and thermal noise at the two antenna ports (√W), seeded: a scene with known content.

    Emitter A (866.5 MHz, −70 dBm) reaches both antennas, B (865.2 MHz, −80 dBm) only the second; noise is
    kTBF with F = 7 dB at the sampled bandwidth.
    """

    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)

    def synthesise(self, t0, n, fs, lo, pose_fn):
        t = t0 + np.arange(n) / fs
        a = np.sqrt(10 ** ((-70 - 30) / 10)) * np.exp(2j * np.pi * (866.5e6 - lo) * t)
        b = np.sqrt(10 ** ((-80 - 30) / 10)) * np.exp(2j * np.pi * (865.2e6 - lo) * t)
        sigma = np.sqrt(K_T0 * fs * 10 ** 0.7 / 2)
        noise = sigma * (self.rng.standard_normal((2, n)) + 1j * self.rng.standard_normal((2, n)))
        return np.stack([a, 0.5 * a + b]) + noise


def make_pluto() -> VirtualPluto:
    return VirtualPluto(TwoToneScene(11), StandaloneTimeline(0.0), rng=np.random.default_rng(12),
                        rx_lo=866_000_000)


@pytest.fixture
def served():
    dev = make_pluto()
    srv = IiodServer(dev, port=0).start()
    yield srv, dev
    srv.stop()


def run(*args, timeout=20) -> subprocess.CompletedProcess:
    exe = shutil.which(args[0])
    if exe is None:
        pytest.skip(f"{args[0]} (libiio-utils) not installed")
    return subprocess.run([exe, *args[1:]], capture_output=True, timeout=timeout)


def test_iio_info_lists_the_pluto(served):
    srv, _ = served
    p = run("iio_info", "-u", srv.uri)
    out = p.stdout.decode()
    assert p.returncode == 0, p.stderr.decode()
    assert "hw_model: Analog Devices PlutoSDR Rev.C" in out
    assert "ad9361-phy,model: ad9361" in out
    for dev in ("ad9361-phy", "cf-ad9361-lpc", "cf-ad9361-dds-core-lpc"):
        assert re.search(rf"iio:device\d: {dev}", out)
    for i in range(4):
        assert f"voltage{i}:  (input, index: {i}, format: le:S12/16>>0)" in out
    assert "frequency_available value: [70000000 1 6000000000]" in out
    assert "sampling_frequency value: 3840000" in out


def test_iio_attr_reads_and_writes_the_lo(served):
    srv, dev = served
    p = run("iio_attr", "-u", srv.uri, "-c", "ad9361-phy", "altvoltage0", "frequency")
    assert p.stdout.decode().strip() == "866000000"
    p = run("iio_attr", "-u", srv.uri, "-c", "ad9361-phy", "RX_LO", "frequency", "915000000")
    assert p.returncode == 0 and dev.rx_lo == 915_000_000
    p = run("iio_attr", "-u", srv.uri, "-c", "ad9361-phy", "RX_LO", "frequency", "7000000000")
    assert p.returncode != 0 and "Invalid argument" in (p.stdout + p.stderr).decode()
    assert dev.rx_lo == 915_000_000
    p = run("iio_attr", "-u", srv.uri, "-i", "-c", "ad9361-phy", "voltage0", "hardwaregain_available")
    assert p.stdout.decode().strip() == "[-1 1 73]"  # the AD9361 gain table below 1.3 GHz


def test_iio_readdev_captures_both_channels_bit_for_bit(served):
    srv, _ = served
    twin = make_pluto()
    n = 4096
    p = run("iio_readdev", "-u", srv.uri, "-b", str(n), "-s", str(n), "cf-ad9361-lpc",
            "voltage0", "voltage1", "voltage2", "voltage3")
    assert p.returncode == 0, p.stderr.decode()
    got = np.frombuffer(p.stdout, "<i2").reshape(n, 4)
    twin.rx_buffer_size = n
    raw, _ = twin.capture()
    want = np.stack([raw[0, :, 0], raw[0, :, 1], raw[1, :, 0], raw[1, :, 1]], axis=1)
    assert np.array_equal(got, want)
    # both channels carry the scene: emitter A on both, B (−1.3 MHz) only on RX2
    spec = [np.abs(np.fft.fft(got[:, 2 * c] + 1j * got[:, 2 * c + 1])) for c in (0, 1)]
    f = np.fft.fftfreq(n, 1 / 3.84e6)
    kb = np.argmin(np.abs(f + 0.8e6))
    assert spec[1][kb] > 10 * spec[0][kb]


def test_pyadi_iio_configures_the_radio_and_receives_what_the_twin_receives(served):
    srv, dev = served
    import adi

    sdr = adi.ad9361(uri=srv.uri)
    twin = make_pluto()
    for radio in (sdr, twin):
        radio.sample_rate = 3_840_000
        radio.rx_lo = 866_000_000
        radio.rx_rf_bandwidth = 3_000_000
        radio.gain_control_mode_chan0 = "manual"
        radio.gain_control_mode_chan1 = "slow_attack"
        radio.rx_hardwaregain_chan0 = 40
        radio.rx_enabled_channels = [0, 1]
        radio.rx_buffer_size = 8192
    assert (dev.rx_rf_bandwidth, dev.gain_control_mode_chan0, dev.rx_hardwaregain_chan0) == (3_000_000, "manual", 40)
    assert dev.gain_control_mode_chan1 == "slow_attack"
    for _ in range(3):
        x, y = sdr.rx(), twin.rx()
        assert len(x) == 2 and all(np.array_equal(a, b) for a, b in zip(x, y))
    assert sdr.rx_hardwaregain_chan1 == twin.rx_hardwaregain_chan1  # the AGC's gain, read back over iiod
    sdr.rx_destroy_buffer()
    with pytest.raises(OSError):
        sdr.rx_lo = 7_000_000_000
    assert dev.rx_lo == 866_000_000
    del sdr
    gc.collect()  # close the context while the server still runs


def test_onboard_sdr_port_over_the_network(served):
    srv, dev = served
    sdr = open_sdr(srv.uri)
    cfg = SdrConfig(rx_buffer_size=3840, rx_hardwaregain=30.0)
    configure(sdr, cfg)
    assert (dev.sample_rate, dev.rx_lo, dev.gain_control_mode_chan1, dev.rx_hardwaregain_chan1) == (
        3_840_000, 866_000_000, "manual", 30)
    twin = make_pluto()
    configure(twin, cfg)
    for _ in range(2):
        assert all(np.array_equal(a, b) for a, b in zip(sdr.rx(), twin.rx()))
    sdr.rx_destroy_buffer()
    del sdr
    gc.collect()


def test_a_streaming_client_and_an_attribute_client_at_once(served):
    srv, dev = served
    import adi

    errors = []

    def stream():
        try:
            s = adi.ad9361(uri=srv.uri)
            s.rx_buffer_size = 4096
            for _ in range(10):
                assert s.rx()[0].shape == (4096,)
            s.rx_destroy_buffer()
            del s
            gc.collect()
        except BaseException as exc:  # noqa: BLE001
            errors.append(exc)

    t = threading.Thread(target=stream)
    t.start()
    for _ in range(5):
        p = run("iio_attr", "-u", srv.uri, "-i", "-c", "ad9361-phy", "voltage0", "sampling_frequency")
        assert p.stdout.decode().strip() == "3840000"
    t.join(30)
    assert not errors, errors


def test_onboard_chain_measures_the_same_over_iiod_as_in_process():
    """ci_smoke's UEs through pyadi-iio and the onboard receiver: the same measurements, bit for bit."""
    receiver = pytest.importorskip("onboard.dsp.receiver")
    from onboard.nr import SrsConfig
    from tools.cmd_pluto_server import build_device
    from tools.scenario import load

    sc = load("ci_smoke")
    ues = [receiver.UeSrs(u.id, SrsConfig(**dict(u.srs))) for u in sc.ues]
    cfg = SdrConfig(rx_lo=sc.gnb.carrier_hz, rx_buffer_size=38_400, rx_hardwaregain=50.0)

    def measure(sdr) -> list:
        configure(sdr, cfg)
        rx = receiver.SrsReceiver(ues, cfg.sample_rate, sc.gnb.n_rb)
        out = []
        for k in range(3):
            out += rx.process(sdr.rx(), capture_time=1.0 * k)
        return out

    local = measure(build_device(sc))
    with IiodServer(build_device(sc), port=0) as srv:
        sdr = open_sdr(srv.uri)
        remote = measure(sdr)
        sdr.rx_destroy_buffer()
        del sdr
        gc.collect()
    assert {m.ue_id for m in local} == {u.id for u in sc.ues}  # both UEs detected and identified
    assert len(remote) == len(local) > 0
    assert remote == local


def test_pyadi_iio_in_real_time_keeps_up_then_loses_what_it_does_not_fetch():
    """Real time: consecutive kernel buffers while the client keeps up; a pause longer than the ring drops some."""
    import adi

    from tests.rf_emulator.test_iiod import ScriptedPluto

    dev = ScriptedPluto()
    with IiodServer(dev, port=0, realtime=True) as srv:
        sdr = adi.ad9361(uri=srv.uri)
        sdr.rx_buffer_size = 19_200  # 5 ms at 3.84 MS/s; the ring holds libiio's default 4 kernel buffers

        def capture_index(radio) -> int:
            i0 = int(radio.rx()[0][0].real)
            return ((i0 + 2048) % 4096) // 7  # ScriptedPluto: I = (n + 7k + 100c) mod 4096 − 2048, n = 0

        first = [capture_index(sdr) for _ in range(4)]
        time.sleep(0.25)  # 50 buffer periods without reading
        after = [capture_index(sdr) for _ in range(6)]
        stats = srv.stream_stats()
        sdr.rx_destroy_buffer()
        del sdr
        gc.collect()
    assert np.all(np.diff(first) >= 1)
    assert after[3] - after[0] == 3  # the four buffers kept in the ring, in order
    assert after[4] - after[3] > 10 and stats.dropped > 10  # then the gap of the dropped ones
