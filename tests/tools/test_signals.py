"""hil run ended by SIGINT or SIGTERM: both MCAPs finished and readable by the standard reader, summary.json
with ``completed: false`` and the signal, one line on stderr, exit code 128 + the signal number.

Each test starts ``hil run ci_smoke`` as its own process (the real command line a user runs), waits until the
flight is under way by the logs' own progress (the onboard log, readable while it is written, has measurements and
has reached a vehicle time), sends the signal to that process by its PID and reads what it left; ``onboard fly``
signalled while it starts up still finishes its flight.mcap.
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

from onboard.mcap_file import iter_recovered, scan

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


FLIGHT_T_S = 14.0  # the signal goes once the onboard log has reached this vehicle time (s)


def _recovered(path: Path) -> list[tuple[str, int, bytes]]:
    """(topic, log time, payload) of every message in file order (also of a file still being written)."""
    return [(ch.topic, m.log_time, bytes(m.data)) for ch, m in iter_recovered(path)]


def _run_and_signal(tmp_path: Path, signum: int, extra: list[str]):
    """Run ``hil run ci_smoke``, wait until the flight is under way by the logs' own progress (the onboard log has
    measurements and has reached :data:`FLIGHT_T_S` of vehicle time: wall time says nothing on a loaded machine),
    note what both logs hold, send the signal; return the exit code, output, run directory and what was held."""
    out = tmp_path / "run"
    env = dict(os.environ, JSBSIM_DEBUG="0", PYTHONUNBUFFERED="1")
    cmd = [sys.executable, "-m", "tools.cli", "run", "ci_smoke", "--out", str(out), "--quiet", *extra]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 240
        f, w = out / "flight.mcap", out / "world.mcap"
        measured = False
        while time.monotonic() < deadline:
            st = scan(f) if f.exists() else None
            if st is not None and st.last_time_ns is not None and st.last_time_ns >= FLIGHT_T_S * 1e9:
                measured = measured or any(ch.topic == "/measurements" for ch, _ in iter_recovered(f))
                if measured:
                    break
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.2)
        else:
            pytest.fail(f"the onboard log never reached t = {FLIGHT_T_S} s")
        before = {"flight": _recovered(f), "world_t": scan(w).last_time_ns / 1e9}
        assert proc.poll() is None, "the run ended before the signal"
        proc.send_signal(signum)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, stdout, stderr, out, before


@pytest.mark.slow
@pytest.mark.parametrize("signum, extra", [
    (signal.SIGTERM, ["--clock", "realtime", "--speedup", "4"]),
    (signal.SIGINT, ["--clock", "realtime", "--speedup", "4", "--onboard", "subprocess"]),
])
def test_signal_finishes_logs_and_summary(tmp_path, signum, extra):
    rc, _stdout, stderr, out, before = _run_and_signal(tmp_path, signum, extra)
    name = signal.Signals(signum).name
    assert rc == 128 + signum, (rc, stderr)
    assert "Traceback" not in stderr, stderr
    assert f"interrupted by {name}" in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is False
    assert summary["interrupted"] == name
    assert f"interrupted by {name}" in summary["note"]
    t_sim = summary["sim_time_s"]
    assert t_sim >= before["world_t"] and t_sim > 10.0  # the world is ahead of the onboard log's FLIGHT_T_S
    n_world, last_world = _count(out / "world.mcap")
    n_flight, last_flight = _count(out / "flight.mcap")
    assert n_world > 100 and n_flight > 100
    # everything up to the signal: the truth reaches the sim time the run stood at, within a truth period
    assert last_world >= t_sim - 0.5, (last_world, t_sim)
    # onboard (its own process with --onboard subprocess) may lag the real-time world on a loaded machine; what it
    # had recorded when the signal came is all there, unchanged, and the log is finished after it
    held = before["flight"]
    assert _recovered(out / "flight.mcap")[: len(held)] == held, "flight.mcap lost or changed what it held"
    assert n_flight >= len(held) and last_flight >= max(t for _, t, _ in held) / 1e9 >= FLIGHT_T_S
    with open(out / "flight.mcap", "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert "/result" in topics  # onboard wrote its result before closing its log


def _catches_sigterm(pid: int) -> bool:
    """Whether process ``pid`` has a SIGTERM handler installed (Linux /proc: the SigCgt mask)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigCgt:"):
            return bool(int(line.split()[1], 16) & (1 << (signal.SIGTERM - 1)))
    return False


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs Linux /proc")
@pytest.mark.parametrize("when", ["handler installed", "log created"])
def test_sigterm_while_onboard_fly_starts_finishes_its_log(tmp_path, when):
    """SIGTERM that reaches ``onboard fly`` while it is still starting up (before its SDR, or while its receiver and
    MAVLink link are being built after flight.mcap was created): the flight is closed as soon as it exists, its
    flight.mcap finished with /result, exit 1 (ended otherwise) with no traceback."""
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    log = tmp_path / "flight.mcap"
    cmd = [sys.executable, "-m", "onboard.cli", "fly", "--sdr", str(ROOT / "tests" / "data" / "flight.mcap"),
           "--mavlink", f"udpin:127.0.0.1:{port}", "--mission", str(ROOT / "tests" / "data" / "mission.toml"),
           "--log", str(log), "--quiet", "--max-turns", "50"]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=dict(os.environ, JSBSIM_DEBUG="0"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            if (log.exists() if when == "log created" else _catches_sigterm(proc.pid)):
                break
            time.sleep(0.002)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 1, (proc.returncode, stderr)
    assert "Traceback" not in stderr and "interrupted; writing the result" in stderr, stderr
    assert json.loads(stdout.splitlines()[-1])["phase"] != "DONE"
    st = scan(log)
    assert st.complete, st.note()
    assert any(ch.topic == "/result" for ch, _ in iter_recovered(log))
