"""The virtual Pluto is ready before it listens, and idle connections cannot lock libiio clients out (issue #16)."""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time

import pytest

from rf_emulator.iiod import MAX_CLIENTS, IiodServer

from .test_iiod_clients import make_pluto

pytestmark = pytest.mark.external


def _tool(name: str) -> str:
    exe = shutil.which(name)
    if exe is None:
        pytest.skip(f"{name} (libiio-utils) not installed")
    return exe


def _closed(s: socket.socket, within_s: float) -> bool:
    """Whether the server closes ``s`` within ``within_s`` seconds (EOF or reset)."""
    s.settimeout(within_s)
    try:
        while True:
            chunk = s.recv(4096)
            if not chunk:
                return True
    except TimeoutError:
        return False
    except OSError:
        return True


def _idle(n: int, port: int, source: str = "127.0.0.1") -> list[socket.socket]:
    socks = []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.bind((source, 0))
        s.connect(("127.0.0.1", port))
        socks.append(s)
    return socks


@pytest.mark.slow
def test_first_read_on_a_cold_kernel_cache_gets_its_full_buffer(tmp_path):
    """A fresh install (empty numba cache): the server compiles before it listens, so the first iio_readdev is
    answered in full (it got 0 bytes, "Unable to refill buffer", while the kernels compiled under its timeout)."""
    readdev = _tool("iio_readdev")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    p = subprocess.Popen([sys.executable, "-m", "tools.cli", "pluto-server", "--scenario", "ci_smoke", "--port", "0"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        uri, lines = None, []
        deadline = time.time() + 120
        while time.time() < deadline and uri is None:
            line = p.stdout.readline()
            if not line:
                break
            lines.append(line)
            m = re.search(r"serving (ip:127\.0\.0\.1:\d+)", line)
            uri = m.group(1) if m else None
        assert uri, "".join(lines)
        n = 4096
        rd = subprocess.run([readdev, "-u", uri, "-b", str(n), "-s", str(n), "cf-ad9361-lpc"], capture_output=True,
                            timeout=60)
        assert rd.returncode == 0, rd.stderr
        assert len(rd.stdout) == n * 4 * 2  # 2 channels × I/Q × int16
        assert any((tmp_path / "numba").rglob("*.nbi"))  # the cache was indeed cold and filled by this server
    finally:
        p.send_signal(signal.SIGTERM)
        p.communicate(timeout=30)


def test_idle_connections_from_one_address_do_not_lock_out_a_libiio_client():
    info = _tool("iio_attr")
    srv = IiodServer(make_pluto(), port=0).start()
    try:
        crowd = _idle(MAX_CLIENTS + 6, srv.port)  # more than the server serves at once, all from 127.0.0.1
        others = _idle(4, srv.port, source="127.0.0.2")  # another address, within its own limit
        time.sleep(0.3)
        r = subprocess.run([info, "-u", srv.uri, "-c", "ad9361-phy", "RX_LO", "frequency"], capture_output=True,
                           timeout=20, text=True)
        assert r.returncode == 0 and int(r.stdout) == 866_000_000, r.stderr
        # the crowd's longest-idle connections made room; the other address kept all of its own
        assert srv.stats["evicted_clients"] >= MAX_CLIENTS + 7 - srv.max_clients_per_address
        assert not any(_closed(s, 0.05) for s in others)
        assert srv.stats["refused_clients"] == 0
        for s in crowd + others:
            s.close()
    finally:
        srv.stop()


def test_an_idle_client_is_closed_after_the_timeout_an_active_one_is_not():
    srv = IiodServer(make_pluto(), port=0, idle_timeout_s=0.6).start()
    try:
        idle, = _idle(1, srv.port)
        active = socket.create_connection(("127.0.0.1", srv.port), timeout=5)
        t0 = time.monotonic()
        for _ in range(6):  # one command every 0.3 s for 1.8 s: never idle for 0.6 s
            active.sendall(b"VERSION\r\n")
            assert active.recv(64).startswith(b"0.24.")
            time.sleep(0.3)
        assert _closed(idle, 0.5)
        assert 0.5 <= time.monotonic() - t0
        active.sendall(b"TIMEOUT 100\r\n")
        assert active.recv(64) == b"0\n"
        assert _closed(active, 2.0)  # and once it stops sending, it goes too
        idle.close()
        active.close()
    finally:
        srv.stop()


def test_newcomer_refused_only_when_every_connection_is_busy():
    srv = IiodServer(make_pluto(), port=0, max_clients_per_address=2).start()
    try:
        busy = []
        for _ in range(2):  # each in the middle of an attribute write, waiting for its payload
            s = socket.create_connection(("127.0.0.1", srv.port), timeout=5)
            s.sendall(b"WRITE ad9361-phy OUTPUT altvoltage0 frequency 100\r\n")
            busy.append(s)
        time.sleep(0.2)
        third = socket.create_connection(("127.0.0.1", srv.port), timeout=5)
        assert _closed(third, 2.0)
        assert srv.stats["refused_clients"] == 1 and srv.stats["evicted_clients"] == 0
        for s in busy:
            s.close()
    finally:
        srv.stop()


def test_bad_limits_are_refused():
    with pytest.raises(ValueError, match="idle_timeout_s"):
        IiodServer(make_pluto(), port=0, idle_timeout_s=-1)
    with pytest.raises(ValueError, match="max_clients_per_address"):
        IiodServer(make_pluto(), port=0, max_clients_per_address=0)
    p = subprocess.run([sys.executable, "-m", "tools.cli", "pluto-server", "--scenario", "ci_smoke",
                        "--max-per-address", "0"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "--max-per-address 0" in p.stderr
