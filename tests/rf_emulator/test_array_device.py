"""The baselines' array device ``lawnhil-array`` in the virtual iiod context, read with libiio (pylibiio) through
``onboard.array_port``: the windows queued arrive bit for bit, in order, with their slot; an empty queue is a
refused refill, not a hang; the Pluto's own stream is untouched beside it."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.array_port import ArrayPort, ArrayPortError
from rf_emulator.array_device import DEVICE_NAME, QUEUE_LIMIT, ArraySource, array_device
from rf_emulator.iio_context import pluto_context
from rf_emulator.iiod import IiodServer
from rf_emulator.pluto import StandaloneTimeline, VirtualPluto

pytestmark = pytest.mark.external


class Noise:
    def __init__(self):
        self.rng = np.random.default_rng(3)

    def synthesise(self, t0, n, fs, lo, pose_fn):
        return 1e-6 * (self.rng.standard_normal((2, n)) + 1j * self.rng.standard_normal((2, n)))


@pytest.fixture
def served():
    pluto = VirtualPluto(Noise(), StandaloneTimeline(0.0), rng=np.random.default_rng(4), rx_lo=866_000_000)
    source = ArraySource(elements=3, samples=200, sample_rate=61.44e6, lsb_w=1e-3)
    ctx = pluto_context(pluto, uri="ip:127.0.0.1")
    ctx.devices.append(array_device(source))
    srv = IiodServer(pluto, port=0, context=ctx).start()
    yield srv, source
    srv.stop()


def window(rng, n_el=3, n=200):
    return 1e-3 * (rng.integers(-3000, 3000, (n_el, n)) + 1j * rng.integers(-3000, 3000, (n_el, n)))


def test_libiio_reads_the_queued_windows_bit_for_bit_with_their_slot(served):
    srv, source = served
    port = ArrayPort(srv.uri)
    try:
        assert (port.elements, port.samples, port.sample_rate) == (3, 200, 61.44e6)
        rng = np.random.default_rng(1)
        sent = [(40 + 5 * i, window(rng)) for i in range(3)]
        for slot, y in sent:
            source.push(slot, y)
        for slot, y in sent:
            w = port.read()
            want = np.clip(np.rint(y.real / 1e-3), -2048, 2047) + 1j * np.clip(np.rint(y.imag / 1e-3), -2048, 2047)
            assert w.slot == slot and w.samples.shape == (3, 200)
            np.testing.assert_array_equal(w.samples, want)  # 12-bit saturated, I/Q of each element in turn
        assert source.clipped > 0  # ±3000 LSB was asked for: saturated at the ADC's range
        assert port.read() is None and port.refused == 1  # nothing queued: EAGAIN, at once
        source.push(99, window(rng))
        assert port.read().slot == 99  # and the device serves again
    finally:
        port.close()


def test_a_full_queue_drops_the_oldest_window(served):
    srv, source = served
    rng = np.random.default_rng(2)
    for k in range(QUEUE_LIMIT + 2):
        source.push(k, window(rng))
    assert source.dropped == 2 and source.pending == QUEUE_LIMIT
    port = ArrayPort(srv.uri)
    try:
        assert port.read().slot == 2
    finally:
        port.close()


def test_the_pluto_still_streams_and_a_missing_device_is_named(served):
    from onboard.sdr import close_sdr, open_sdr

    srv, _ = served
    sdr = open_sdr(srv.uri)
    try:
        sdr.rx_buffer_size = 1024
        assert len(sdr.rx()[0]) == 1024
    finally:
        close_sdr(sdr)
    with pytest.raises(ArrayPortError, match="no IIO device 'nope'.*" + DEVICE_NAME):
        ArrayPort(srv.uri, "nope")
    with pytest.raises(ValueError, match="window of shape"):
        served[1].push(1, np.zeros((2, 200)))
