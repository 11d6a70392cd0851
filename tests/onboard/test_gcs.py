"""GCS telemetry: the v1 datagram format over UDP, garbage ignored, and `onboard gcs` showing the table."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from onboard.gcs import FORMAT_VERSION, GcsReceiver, GcsSender, parse_addr, render_table, status_message
from onboard.localise import UeEstimate

ROOT = Path(__file__).resolve().parents[2]


class _V:
    lat, lon, rel_alt, enu = 45.5, 9.04, 25.0, (10.0, -5.0, 25.0)
    vel_ned, mode, armed, battery_pct, voltage_v = (1.0, 2.0, 0.0), "GUIDED", True, 80.0, 15.9


def _ests():
    a = UeEstimate("UE1", True, 120, 40, (1.0, 2.0), (45.50001, 9.04001), (1.5, 2.5), (45.50002, 9.04002),
                   [[0.25, 0.0], [0.0, 0.36]], -20.0, 2.1, 2.0, "path_loss")
    return {"UE1": a, "UE2": UeEstimate("UE2")}


def test_status_message_format():
    m = status_message("status", 7, 12.5, "m", "REFINE", _V(), _ests())
    assert m["v"] == FORMAT_VERSION == 1 and m["type"] == "status" and m["seq"] == 7 and m["t"] == 12.5
    assert m["uav"]["east"] == 10.0 and m["uav"]["alt_m"] == 25.0 and m["battery"]["remaining_pct"] == 80.0
    u1, u2 = m["ues"]
    assert u1["estimate"] == {"east": 1.5, "north": 2.5, "lat": 45.50002, "lon": 9.04002}  # steer = path_loss
    assert u1["cov"] == [[0.25, 0.0], [0.0, 0.36]] and u1["n"] == 120
    assert u2 == {"id": "UE2", "found": False, "n": 0, "estimate": None, "mean_shift": None, "path_loss": None,
                  "cov": None}
    json.dumps(m)
    t = render_table(m)
    assert "REFINE" in t and "UE1" in t and "MISS" in t and "0.8" in t  # σ = sqrt(0.25 + 0.36)


def test_udp_round_trip_and_garbage_is_ignored():
    rx = GcsReceiver("127.0.0.1:0")
    tx = GcsSender(rx.addr)
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        junk.sendto(b"\xff\xfe not json", rx.addr)
        junk.sendto(json.dumps({"v": 99, "type": "status"}).encode(), rx.addr)
        assert tx.send(status_message("final", tx.seq, 3.0, "m", "RTL", _V(), _ests()))
        got = rx.receive(timeout=2.0)
        assert got["type"] == "final" and got["ues"][0]["id"] == "UE1"
        assert rx.rejected == 2
        assert rx.receive(timeout=0.05) is None
    finally:
        junk.close()
        tx.close()
        rx.close()


def test_parse_addr():
    assert parse_addr("10.0.0.2:14600") == ("10.0.0.2", 14600)
    assert parse_addr("14600") == ("127.0.0.1", 14600)
    with pytest.raises(ValueError, match="HOST:PORT"):
        parse_addr("host:port")
    with pytest.raises(ValueError, match="1..65535"):
        parse_addr("h:70000")


def test_onboard_gcs_command_prints_the_table():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen([sys.executable, "-m", "onboard.cli", "gcs", "--listen", f"127.0.0.1:{port}",
                             "--count", "1", "--timeout", "20"], stdout=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    try:
        assert "listening on udp 127.0.0.1" in proc.stdout.readline()
        tx = GcsSender(("127.0.0.1", port))
        tx.sock.sendto(b"garbage", ("127.0.0.1", port))
        tx.send(status_message("status", 0, 1.0, "demo", "PERIMETER", _V(), _ests()))
        out, _ = proc.communicate(timeout=20)
        tx.close()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0
    assert "phase=PERIMETER" in out and "UE1" in out and "UE2" in out
    assert "ignored 1 datagram" in out


def test_sender_binds_loopback_or_connects_and_warns(caplog):
    """Never a socket on every interface (issue #16): to loopback it binds 127.0.0.1 before its first datagram; to
    another host it is connected (the kernel's route address, others' datagrams dropped) and says it is exposed."""
    import logging

    rx = GcsReceiver("127.0.0.1:0")
    tx = GcsSender(f"127.0.0.1:{rx.addr[1]}")
    try:
        assert tx.sock.getsockname()[0] == "127.0.0.1" and tx.exposure is None and rx.exposure is None
        assert tx.send({"v": 1, "type": "status", "ues": []}) and rx.receive(2.0)["type"] == "status"
    finally:
        tx.close()
        rx.close()
    with caplog.at_level(logging.WARNING, logger="onboard.gcs"):
        far = GcsSender("192.0.2.7:14600")  # TEST-NET-1: never a real host
        wide = GcsReceiver("0.0.0.0:0")
    try:
        assert far.exposure == ("onboard gcs: the telemetry sent to it is exposed on 192.0.2.7:14600 (not loopback); "
                                "anyone on that network can reach it")
        assert wide.exposure.startswith("onboard gcs: the telemetry listener is exposed on 0.0.0.0:")
        assert [r.getMessage() for r in caplog.records] == [far.exposure, wide.exposure]
        if far.connected:  # a route exists: bound to its address, not 0.0.0.0
            assert far.sock.getsockname()[0] != "0.0.0.0" and far.sock.getpeername() == ("192.0.2.7", 14600)
        else:
            assert far.errors == 1
    finally:
        far.close()
        wide.close()
