"""`hil sitl` runs paced, prints where it listens, and a pymavlink client gets its heartbeats."""

import os
import subprocess
import sys
import time

import pytest

from .helpers import mavutil


def test_hil_sitl_listens_and_streams():
    env = dict(os.environ, JSBSIM_DEBUG="0", PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "sitl", "--home", "45.4642,9.19,120", "--speedup",
                             "4", "--port", "0", "--duration", "12"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)
    try:
        first = proc.stdout.readline()
        tcp = proc.stdout.readline()
        assert first.startswith("hil sitl: F450 at 45.4642000,9.1900000,120.0 m")
        assert "TCP  127.0.0.1:" in tcp and "pymavlink tcp:127.0.0.1:" in tcp
        port = int(tcp.split("TCP  127.0.0.1:")[1].split()[0])
        c = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255, autoreconnect=False)
        hb = c.wait_heartbeat(timeout=5)
        assert hb is not None and hb.get_srcSystem() == 1 and hb.type == mavutil.mavlink.MAV_TYPE_QUADROTOR
        c.mav.request_data_stream_send(1, 1, mavutil.mavlink.MAV_DATA_STREAM_POSITION, 4, 1)
        t0 = time.monotonic()
        gp = c.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=5)
        assert gp is not None and gp.lat == pytest.approx(454642000, abs=500)
        assert time.monotonic() - t0 < 5
        c.close()
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_hil_sitl_rejects_a_bad_home():
    r = subprocess.run([sys.executable, "-m", "tools.cli", "sitl", "--home", "45.4,nine"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "--home" in r.stderr and "LAT,LON,ALT" in r.stderr


def test_hil_sitl_gcs_links_and_a_port_in_use():
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    port = s.getsockname()[1]
    try:
        r = subprocess.run([sys.executable, "-m", "tools.cli", "sitl", "--home", "45.4642,9.19,120", "--gcs",
                            f"tcpin:127.0.0.1:{port}"], capture_output=True, text=True, timeout=60)
    finally:
        s.close()
    assert r.returncode == 2 and "already in use" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run([sys.executable, "-m", "tools.cli", "sitl", "--home", "45.4642,9.19,120", "--speedup", "10",
                        "--gcs", "udpin:127.0.0.1:0", "--duration", "1"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert len(lines) == 2 and lines[1].startswith("  UDP  127.0.0.1:") and "TCP" not in r.stdout  # no 5760
