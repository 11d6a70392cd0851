"""A whole lockstep flight with onboard in its own process behind the iiod server is the in-process flight."""

from __future__ import annotations

import hashlib

import pytest

from onboard.log import iter_iq, iter_topic
from tools.runner import run
from tools.scenario import load

pytestmark = [pytest.mark.slow, pytest.mark.external]


def _iq_digest(path) -> tuple[int, str]:
    h, n = hashlib.sha1(), 0
    for rec in iter_iq(path):
        for b in rec.buffers:
            h.update(b.tobytes())
        n += 1
    return n, h.hexdigest()


def test_ci_smoke_over_iiod_flies_the_in_process_flight(tmp_path):
    sc = load("ci_smoke")
    a = run(sc, tmp_path / "in", onboard="inprocess", progress=False)
    assert a.summary["phase"] == "DONE"
    b = run(sc, tmp_path / "sub", onboard="subprocess", progress=False)
    assert b.summary["phase"] == "DONE" and not b.summary.get("note"), b.summary.get("note")
    fa, fb = tmp_path / "in" / "flight.mcap", tmp_path / "sub" / "flight.mcap"
    n, digest = _iq_digest(fa)
    assert n > 50 and (n, digest) == _iq_digest(fb)  # every I/Q buffer, bit for bit
    ma = [v for _, v in iter_topic(fa, "/measurements")]
    mb = [v for _, v in iter_topic(fb, "/measurements")]
    assert len(ma) > 10 and ma == mb
    ea = [v for _, v in iter_topic(fa, "/estimates")]
    assert ea == [v for _, v in iter_topic(fb, "/estimates")]
