"""`hil pluto-server`: a scenario's virtual Pluto served to the iio tools from its own process."""

from __future__ import annotations

import re
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from tools.cmd_pluto_server import build_device
from tools.scenario import load

pytestmark = pytest.mark.external


def _tool(name: str) -> str:
    exe = shutil.which(name)
    if exe is None:
        pytest.skip(f"{name} (libiio-utils) not installed")
    return exe


def _start(*args: str) -> tuple[subprocess.Popen, str]:
    p = subprocess.Popen([sys.executable, "-m", "tools.cli", "pluto-server", *args], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 30
    lines = []
    while time.time() < deadline:
        line = p.stdout.readline()
        if not line:
            break
        lines.append(line)
        m = re.search(r"serving (ip:127\.0\.0\.1:\d+)", line)
        if m:
            return p, m.group(1)
    p.kill()
    p.wait()
    raise AssertionError(f"pluto-server did not come up: {''.join(lines)} {p.stderr.read()}")


def test_pluto_server_serves_the_scenario_radio():
    readdev, attr = _tool("iio_readdev"), _tool("iio_attr")
    scenario = load("ci_smoke")
    p, uri = _start("--scenario", "ci_smoke", "--port", "0")
    try:
        lo = subprocess.run([attr, "-u", uri, "-c", "ad9361-phy", "RX_LO", "frequency"], capture_output=True,
                            timeout=20, text=True)
        assert int(lo.stdout) == int(round(scenario.gnb.carrier_hz))
        n = 2048
        rd = subprocess.run([readdev, "-u", uri, "-b", str(n), "-s", str(n), "cf-ad9361-lpc"], capture_output=True,
                            timeout=60)
        assert rd.returncode == 0, rd.stderr
        got = np.frombuffer(rd.stdout, "<i2").reshape(n, 4)
    finally:
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=20)
    assert p.returncode == 0, err
    assert "stopped" in out and "1 captures" in out
    # the same scenario and seed in-process: the very same first capture
    twin = build_device(scenario)
    twin.rx_buffer_size = n
    raw, _ = twin.capture()
    assert np.array_equal(got, raw.transpose(1, 0, 2).reshape(n, 4))


def test_pluto_server_refuses_a_bad_scenario(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("seed = 'x'\n")
    p = subprocess.run([sys.executable, "-m", "tools.cli", "pluto-server", "--scenario", str(bad), "--port", "0"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "bad.toml" in p.stderr
