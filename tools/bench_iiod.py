"""`hil bench iiod`: complex samples per second the iiod server delivers to pyadi-iio over loopback, two channels.

The server runs in this process; the client is pyadi-iio (``adi.ad9361("ip:127.0.0.1:PORT")``, libiio 0.24's
network backend) in a process of its own, as the onboard stack runs when it is not in-process. It times
``rx()`` calls of two enabled RX channels and counts complex samples of both channels per second.

Two figures:

``msps``
    the transport: the device behind the server replays kernel buffers recorded once from a real
    ``VirtualPluto`` (its raw ``capture()``), so the figure is iiod + TCP + libiio + pyadi-iio, not scene
    synthesis. Target ≥ 4 × 7.68 MS/s (two channels at 3.84 MS/s).
``msps_libiio_refill``
    the same transport timed at libiio's ``Buffer.refill()`` alone: what the server and the network backend
    deliver before pyadi-iio demultiplexes the channels (``iio_channel_read``, per-sample 12-bit sign extension
    in libiio 0.24) and builds complex arrays, which is most of a ``rx()`` call at these rates.
``msps_virtual_pluto``
    end to end with a ``VirtualPluto`` synthesising a thermal-noise scene for every buffer (lower: the receive
    model's filtering and the scene cost more than the transport).

The machine is shared: expect ±30 % between runs.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np

from rf_emulator.iiod import IiodServer
from rf_emulator.pluto import StandaloneTimeline, VirtualPluto

K_T0 = 1.380649e-23 * 290.0

_CLIENT = r"""
import json, sys, time
import adi
uri, n, count = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
sdr = adi.ad9361(uri=uri)
sdr.rx_enabled_channels = [0, 1]
sdr.rx_buffer_size = n
sdr.rx()  # buffer creation and first refill out of the timing
t0 = time.perf_counter()
for _ in range(count):
    x = sdr.rx()
dt = time.perf_counter() - t0
assert len(x) == 2 and x[0].shape == (n,)
t0 = time.perf_counter()
for _ in range(count):
    sdr._rxbuf.refill()  # libiio's network transport alone, without pyadi-iio's per-channel demux
dt_refill = time.perf_counter() - t0
sdr.rx_destroy_buffer()
print(json.dumps({"seconds": dt, "seconds_refill": dt_refill, "samples": 2 * n * count}))
"""


class NoiseScene:
    """Thermal noise kTBF (F = 7 dB) at both antenna ports, seeded."""

    def __init__(self, seed: int = 0):
        self.rng = np.random.default_rng(seed)

    def synthesise(self, t0, n, fs, lo, pose_fn):
        sigma = np.sqrt(K_T0 * fs * 10 ** 0.7 / 2)
        return sigma * (self.rng.standard_normal((2, n)) + 1j * self.rng.standard_normal((2, n)))


class RecordedCaptures:
    """``adi.ad9361``-like device replaying raw captures recorded from a VirtualPluto (cycled)."""

    def __init__(self, source: VirtualPluto, n: int, count: int = 4):
        source.rx_enabled_channels = [0, 1]
        source.rx_buffer_size = n
        source.rx_destroy_buffer()
        self._raw = [source.capture()[0] for _ in range(count)]
        self._k = 0
        self.sample_rate = source.sample_rate
        self.rx_lo = source.rx_lo
        self.rx_rf_bandwidth = source.rx_rf_bandwidth
        self.gain_control_mode_chan0 = self.gain_control_mode_chan1 = "manual"
        self.rx_hardwaregain_chan0 = self.rx_hardwaregain_chan1 = 50.0
        self.rx_enabled_channels = [0, 1]
        self.rx_buffer_size = n

    def rx_destroy_buffer(self):
        pass

    def capture(self):
        raw = self._raw[self._k % len(self._raw)]
        self._k += 1
        if raw.shape[1] != self.rx_buffer_size or len(self.rx_enabled_channels) != 2:
            raise RuntimeError("RecordedCaptures replays two channels of the recorded length only")
        return raw, 0.0

    def rx(self):
        raw, _ = self.capture()
        return [raw[i, :, 0] + 1j * raw[i, :, 1] for i in range(2)]


def _measure(device, n: int, count: int) -> tuple[float, float]:
    """(MS/s through pyadi-iio's rx(), MS/s through libiio's refill alone), complex samples of both channels."""
    with IiodServer(device, port=0) as srv:
        p = subprocess.run([sys.executable, "-c", _CLIENT, srv.uri, str(n), str(count)],
                           capture_output=True, timeout=300, text=True)
    if p.returncode != 0:
        raise RuntimeError(f"bench iiod client failed: {p.stderr.strip()[-2000:]}")
    r = json.loads(p.stdout.strip().splitlines()[-1])
    return r["samples"] / r["seconds"] / 1e6, r["samples"] / r["seconds_refill"] / 1e6


def _pluto() -> VirtualPluto:
    return VirtualPluto(NoiseScene(1), StandaloneTimeline(0.0), rng=np.random.default_rng(2), rx_lo=866_000_000)


def run(quick: bool = False) -> dict:
    """Measure; ``quick`` shortens the runs (smoke test). Returns ``msps`` and the details."""
    n = 1 << 16
    count = 40 if quick else 400
    t0 = time.perf_counter()
    msps, msps_refill = _measure(RecordedCaptures(_pluto(), n), n, count)
    count_vp = 4 if quick else 40
    msps_vp, _ = _measure(_pluto(), n, count_vp)
    return {
        "msps": round(msps, 2),
        "target_msps": 4 * 7.68,
        "msps_libiio_refill": round(msps_refill, 2),
        "msps_virtual_pluto": round(msps_vp, 2),
        "buffer_samples": n,
        "buffers": count,
        "channels": 2,
        "seconds": round(time.perf_counter() - t0, 2),
    }


def main(argv: list[str] | None = None) -> int:
    print(json.dumps(run(quick="--quick" in (argv or []))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
