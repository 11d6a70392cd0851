"""hil run ended by SIGINT or SIGTERM: both MCAPs finished and readable by the standard reader, summary.json
with ``completed: false`` and the signal, one line on stderr, exit code 128 + the signal number.

Each test starts ``hil run ci_smoke`` as its own process (the real command line a user runs), waits until the
flight is under way (the onboard log has measurements in it, as seen through the world log growing), sends the
signal to that process by its PID and reads what it left.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from onboard.mcap_file import iter_recovered

ROOT = Path(__file__).resolve().parents[2]


def _count(path: Path) -> tuple[int, float]:
    """Messages and the last log time (s) of an MCAP, through the summary-using reader a user takes."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, f"{path.name} has no summary section: not finished"
        n, last = 0, 0
        for _schema, _channel, message in reader.iter_messages():
            n += 1
            last = max(last, message.log_time)
    return n, last / 1e9


def _run_and_signal(tmp_path: Path, signum: int, extra: list[str], wait_s: float):
    out = tmp_path / "run"
    env = dict(os.environ, JSBSIM_DEBUG="0", PYTHONUNBUFFERED="1")
    cmd = [sys.executable, "-m", "tools.cli", "run", "ci_smoke", "--out", str(out), "--quiet", *extra]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        # under way: the onboard log (readable while it is written: onboard.mcap_file) has measurements in it
        while time.monotonic() < deadline:
            f = out / "flight.mcap"
            if f.exists() and any(ch.topic == "/measurements" for ch, _ in iter_recovered(f)):
                break
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.1)
        time.sleep(wait_s)
        assert proc.poll() is None, "the run ended before the signal"
        proc.send_signal(signum)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, stdout, stderr, out


@pytest.mark.slow
@pytest.mark.parametrize("signum, extra", [
    (signal.SIGTERM, ["--clock", "realtime", "--speedup", "4"]),
    (signal.SIGINT, ["--clock", "realtime", "--speedup", "4", "--onboard", "subprocess"]),
])
def test_signal_finishes_logs_and_summary(tmp_path, signum, extra):
    rc, _stdout, stderr, out = _run_and_signal(tmp_path, signum, extra, wait_s=8.0)
    name = signal.Signals(signum).name
    assert rc == 128 + signum, (rc, stderr)
    assert "Traceback" not in stderr, stderr
    assert f"interrupted by {name}" in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is False
    assert summary["interrupted"] == name
    assert f"interrupted by {name}" in summary["note"]
    t_sim = summary["sim_time_s"]
    assert t_sim > 10.0  # 8 s wall at 4x, less the start-up
    n_world, last_world = _count(out / "world.mcap")
    n_flight, last_flight = _count(out / "flight.mcap")
    assert n_world > 100 and n_flight > 100
    # everything up to the signal: the truth reaches the sim time the run stood at, within a truth period
    assert last_world >= t_sim - 0.5, (last_world, t_sim)
    # onboard logs once per turn (one capture a second); its process ends a moment after the harness got the
    # signal while the real-time world runs on: a few capture intervals at the speed-up
    assert last_flight >= t_sim - 5.0, (last_flight, t_sim)
    with open(out / "flight.mcap", "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert "/result" in topics  # onboard wrote its result before closing its log
