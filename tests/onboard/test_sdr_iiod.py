"""onboard.sdr's ip: path against the harness's iiod server, from a process of its own as onboard runs."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from rf_emulator.iiod import IiodServer
from rf_emulator.pluto import StandaloneTimeline, VirtualPluto

pytestmark = pytest.mark.external

_CHILD = r"""
import sys
from onboard.sdr import SdrConfig, configure, open_sdr
sdr = open_sdr(sys.argv[1])
configure(sdr, SdrConfig(rx_buffer_size=4096))
x = sdr.rx()
assert len(x) == 2 and x[0].shape == (4096,)
class Flight:  # the SDR held in a reference cycle, as a flight object holds it, until the interpreter exits
    pass
f = Flight()
f.sdr, f.me = sdr, f
print("ok")
"""


class Noise:
    def __init__(self):
        self.rng = np.random.default_rng(5)

    def synthesise(self, t0, n, fs, lo, pose_fn):
        return 1e-6 * (self.rng.standard_normal((2, n)) + 1j * self.rng.standard_normal((2, n)))


def test_a_process_holding_its_sdr_in_a_cycle_exits_cleanly():
    """pylibiio 0.25 segfaults when a buffer outlives its context in one garbage cycle; the port prevents it."""
    dev = VirtualPluto(Noise(), StandaloneTimeline(0.0), rng=np.random.default_rng(6))
    with IiodServer(dev, port=0) as srv:
        p = subprocess.run([sys.executable, "-c", _CHILD, srv.uri], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, (p.returncode, p.stderr[-2000:])
    assert p.stdout.strip() == "ok"
    assert dev.sample_rate == 3_840_000 and dev.rx_lo == 866_000_000
