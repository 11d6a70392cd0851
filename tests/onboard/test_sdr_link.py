"""A USB disconnect of the SDR (rx() raises): onboard counts it, re-opens a URI SDR, retries an injected one, and
ends the search with "SDR lost" when it does not come back (onboard.sdr_link)."""

from __future__ import annotations

import errno

import pytest

import onboard.sdr
from onboard.flight import Flight
from onboard.mission_config import MissionConfig
from onboard.sdr_link import REOPEN_AFTER_S, SdrLink
from tests.onboard.test_flight_peer import SIX_UES, LockstepSdr, ScriptedCopter, SyntheticReceiver, mission_dict


class DyingSdr(LockstepSdr):
    """A lockstep SDR whose rx() raises ENODEV (the world still moves on, as a blocking read that times out) while
    the copter's time is in ``dead`` = (start, end)."""

    def __init__(self, copter, dead=(None, None), **kw):
        super().__init__(copter, **kw)
        self.dead = dead
        self.failed = 0
        self.settings = []

    def __setattr__(self, name, value):
        if name.startswith(("sample_rate", "rx_lo", "rx_hardwaregain")) and "settings" in self.__dict__:
            self.settings.append(name)
        super().__setattr__(name, value)

    def rx(self):
        bufs = super().rx()
        a, b = self.dead
        if a is not None and a <= self.copter.t and (b is None or self.copter.t < b):
            self.failed += 1
            raise OSError(errno.ENODEV, "No such device")
        return bufs


def run(sdr, copter, src=None, max_turns=1500, **mission):
    rx = SyntheticReceiver(sdr, SIX_UES)
    f = Flight(src if src is not None else sdr, copter.url, MissionConfig.from_dict(mission_dict(**mission)),
               receiver=rx)  # fmt: skip
    try:
        while f.turn < max_turns and f.step():
            pass
        res = f.close()
        copter.drain_input()
    finally:
        copter.close()
    return res, f


def texts(copter):
    return [m.text for _, m in copter.from_onboard("STATUSTEXT")]


def test_an_injected_sdr_that_raises_for_a_while_is_ridden_out():
    c = ScriptedCopter()
    sdr = DyingSdr(c, dead=(60.0, 75.0))
    res, f = run(sdr, c)
    assert res.phase == "DONE" and res.reason == "complete" and res.missing == []
    assert res.sdr_errors == sdr.failed == 15 and res.buffers_lost == 15 and res.sdr_reopens == 0
    assert f.sdr_link.outages == 1 and not f.sdr_link.down
    tx = texts(c)
    assert "SRS: SDR lost, reconnecting" in tx
    assert any(t in tx for t in ("SRS: SDR back after 14 s", "SRS: SDR back after 15 s"))  # 15 failed 1 s turns


def test_an_sdr_that_never_comes_back_ends_the_search_with_sdr_lost():
    c = ScriptedCopter()
    sdr = DyingSdr(c, dead=(60.0, None))
    res, f = run(sdr, c, safety={"sdr_lost_s": 20.0})
    assert res.phase == "DONE" and res.reason == "SDR lost"
    rtl = [e["t"] for e in res.timeline if e["event"] == "phase" and e["phase"] == "RTL"]
    assert rtl == [pytest.approx(60.0 + 20.0, abs=1.5)]
    assert "SRS: SDR lost for 20 s" in texts(c)
    assert not c.armed and c.pos[2] == 0.0


def test_a_uri_sdr_is_reopened_and_configured_again(monkeypatch):
    c = ScriptedCopter()
    first = DyingSdr(c, dead=(60.0, None))  # this device is gone for good; its replacement works
    opened = []

    def fake_open(src):
        assert src == "ip:192.0.2.1"
        if opened and c.t < 60.0 + 3 * REOPEN_AFTER_S:
            raise OSError(errno.ECONNREFUSED, "Connection refused")  # not back yet
        dev = first if not opened else DyingSdr(c)
        opened.append((c.t, dev))
        return dev

    monkeypatch.setattr(onboard.sdr, "open_sdr", fake_open)
    res, f = run(first, c, src="ip:192.0.2.1")
    assert res.phase == "DONE" and res.reason == "complete"
    assert len(opened) == 2 and f.sdr is opened[1][1] and f.sdr_link.sdr is f.sdr
    assert res.sdr_reopens >= 2  # the refused attempt, then the one that worked
    assert "rx_lo" in opened[1][1].settings  # the mission's radio settings written to the new device


def test_sdr_link_counts_isolated_losses_without_an_outage():
    class Flaky:
        def __init__(self):
            self.n = 0

        def rx(self):
            self.n += 1
            if self.n % 3 == 0:
                raise TimeoutError("overflow")
            return [[0j], [0j]]

    link = SdrLink(Flaky(), lost_s=5.0)
    got = [link.rx(float(t)) for t in range(30)]
    assert sum(g is None for g in got) == 10 and link.errors == 10
    assert link.outages == 0 and not link.lost


def test_an_sdr_that_raises_without_the_world_moving_does_not_hang_the_flight():
    """Nothing advances (in lockstep the world moves only in rx()): the onboard clock extrapolates, the search ends,
    and with neither SDR nor vehicle time for safety.sdr_lost_s the flight software stops instead of spinning."""
    c = ScriptedCopter()

    class Frozen(DyingSdr):
        def rx(self):
            if self.copter.t >= 60.0:
                raise OSError(errno.EPIPE, "Broken pipe")  # and the world stands still
            return super().rx()

    res, f = run(Frozen(c), c, max_turns=5000, safety={"sdr_lost_s": 10.0})
    assert f.ended and f.turn < 200
    assert res.reason == "SDR lost" and res.phase == "RTL"  # it asked for RTL; nothing could answer
