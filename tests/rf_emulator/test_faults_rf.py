"""Harness RF faults in rf_emulator: a UE falls silent exactly in its window and the other UE's signal keeps its
bytes; the Pluto loses a burst of buffers (the timeline told how many); rx() raises OSError(ENODEV) while the
USB link is down — in-process, and over iiod where the server drops the client and a reconnect works after."""

from __future__ import annotations

import errno
import math

import numpy as np
import pytest

from onboard.nr import SrsConfig
from rf_emulator.antenna import UavAntennas
from rf_emulator.iiod import IiodServer
from rf_emulator.pluto import StandaloneTimeline, UsbDisconnected, VirtualPluto
from rf_emulator.scene import Environment, RfScene, UavPose
from rf_emulator.ue import Ue

FS = 3.84e6
FC = 2.4e9
POSE = UavPose(position_enu=[0.0, 0.0, 25.0])


def two_ue_scene(noise="off"):
    ues = [Ue("A", SrsConfig(c_srs=1, b_srs=1, n_rrc=0, n_shift=1), position_enu=np.array([30.0, 10.0, 1.5])),
           Ue("B", SrsConfig(c_srs=1, b_srs=1, n_rrc=1, n_shift=1, n_cs=3), position_enu=np.array([-20.0, 5.0, 1.5]))]
    env = Environment(model="UMa", los="los", shadowing=False, multipath=False)
    return RfScene(ues, (-400.0, 300.0, 25.0), env, carrier_hz=FC, rng=np.random.default_rng(2), noise=noise,
                   uav_antennas=UavAntennas.isotropic())


def test_a_silent_ue_is_silent_exactly_in_its_window_and_the_other_keeps_its_bytes():
    n = 1920 * 40  # 20 ms: 40 slots, an SRS every slot
    ref = two_ue_scene().synthesise(0.0, n, FS, int(FC), lambda t: POSE)
    scene = two_ue_scene()
    scene.set_ue_active("B", False, 0.005)
    scene.set_ue_active("B", True, 0.0125)
    y = scene.synthesise(0.0, n, FS, int(FC), lambda t: POSE)
    diff = np.abs(y - ref).max(axis=0)
    changed = np.flatnonzero(diff > 1e-12)
    slot = 1920  # samples per 0.5 ms slot at 3.84 MS/s
    assert changed.min() >= 10 * slot and changed.max() < 25 * slot, (changed.min(), changed.max())
    # what disappeared is B's SRS: silent B = reference minus a B-only synthesis in those slots
    b_only = two_ue_scene()
    b_only.set_ue_active("A", False)
    yb = b_only.synthesise(0.0, n, FS, int(FC), lambda t: POSE)
    w = slice(10 * slot, 25 * slot)
    assert np.allclose(y[:, w], (ref - yb)[:, w], atol=1e-9 * np.abs(ref).max())
    assert np.abs(yb[:, w]).max() > 0  # B did transmit there in the reference
    # link report: silent inside, back after
    assert scene.ue_active("B", 0.006) is False and scene.ue_active("B", 0.013) is True
    inside = [r for r in scene.link_report(0.006, POSE) if r["ue_id"] == "B"]
    after = [r for r in scene.link_report(0.013, POSE) if r["ue_id"] == "B"]
    assert all(r["transmitting"] is False and r["rx_power_dbm"] == -math.inf for r in inside)
    assert all("transmitting" not in r and math.isfinite(r["rx_power_dbm"]) for r in after)
    with pytest.raises(KeyError, match="no UE 'Z'"):
        scene.set_ue_active("Z", False)


def test_muting_draws_nothing_random():
    a, b = two_ue_scene(noise="pool"), two_ue_scene(noise="pool")
    b.set_ue_active("A", False, 100.0)  # a switch far in the future changes nothing now
    ya = a.synthesise(0.0, 4096, FS, int(FC), lambda t: POSE)
    yb = b.synthesise(0.0, 4096, FS, int(FC), lambda t: POSE)
    assert np.array_equal(ya, yb)


class CountingTimeline(StandaloneTimeline):
    def __init__(self):
        super().__init__(1.0, POSE)
        self.calls = []

    def next_capture(self, duration_s, lost=0):
        self.calls.append(lost)
        return super().next_capture(duration_s, lost)


def test_overflow_loses_the_next_buffers_and_tells_the_timeline():
    tl = CountingTimeline()
    p = VirtualPluto(two_ue_scene(), tl, np.random.default_rng(0))
    p.rx()
    p.overflow(3)
    p.rx()
    p.rx()
    assert tl.calls == [0, 3, 0]
    assert p.last_capture_start_s == 5.0  # captures 0, (1, 2, 3 lost), 4, 5


def test_rx_raises_enodev_while_usb_is_down_and_time_passes():
    tl = StandaloneTimeline(1.0, POSE)
    p = VirtualPluto(two_ue_scene(), tl, np.random.default_rng(0))
    p.set_usb_connected(False, 1.5)
    p.set_usb_connected(True, 3.5)
    outcomes = []
    for _ in range(6):
        try:
            p.rx()
            outcomes.append("ok")
        except OSError as exc:
            assert isinstance(exc, UsbDisconnected) and exc.errno == errno.ENODEV
            outcomes.append("gone")
    assert outcomes == ["ok", "ok", "gone", "gone", "ok", "ok"]  # captures at 0..5 s; down over [1.5, 3.5)
    assert tl.t == 6.0


def test_iiod_drops_the_client_when_the_device_vanishes_and_serves_a_reconnect():
    adi = pytest.importorskip("adi")
    tl = StandaloneTimeline(1.0, POSE)
    dev = VirtualPluto(two_ue_scene(), tl, np.random.default_rng(0))
    dev.set_usb_connected(False, 0.5)
    dev.set_usb_connected(True, 2.5)
    with IiodServer(dev, port=0, stall_timeout_s=2.0) as srv:
        sdr = adi.ad9361(uri=srv.uri)
        sdr.rx_enabled_channels = [0, 1]
        sdr.rx_buffer_size = 1024
        assert len(sdr.rx()) == 2  # capture at 0 s
        with pytest.raises(Exception):  # noqa: B017 - pylibiio's error for a connection that went away
            sdr.rx()  # capture at 1 s: the device is gone, the server drops the connection
        assert srv.stats["dropped_clients"] >= 1
        del sdr
        failures = 0
        for _ in range(5):  # the onboard stack reconnecting: each failed attempt still uses a capture
            try:
                again = adi.ad9361(uri=srv.uri)
                again.rx_enabled_channels = [0, 1]
                again.rx_buffer_size = 1024
                data = again.rx()
                break
            except Exception:  # noqa: BLE001
                failures += 1
        assert len(data) == 2 and failures >= 1
        assert dev.last_capture_start_s >= 3.0
