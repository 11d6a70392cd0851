"""Issue #16: logs that survive kill -9 of ``hil run``, replay that says a log is truncated, and an ``onboard fly``
child that dies with its parent.

A complete lockstep ``hil run ci_smoke`` is the reference; other runs of the same scenario and seed are killed with
SIGKILL (by the process itself at a known sim time, so the bound is exact, and by the test at a wall-clock moment).
What the plain ``mcap`` reader and the hil recovery path read from the killed run's logs must be a prefix of the
reference run's messages and reach to within 1 s of the sim time the run had reached.
"""

import json
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from onboard.mcap_file import iter_recovered, scan

ROOT = Path(__file__).resolve().parents[2]
ENV = dict(os.environ, JSBSIM_DEBUG="0", PYTHONHASHSEED="0")

# SIGKILL at the first capture at or after sim time argv[1], then `hil` with the rest of argv
KILL_AT = """
import os, signal, sys
import tools.runner as r
T = float(sys.argv[1])
_update = r.Progress.update
def update(self, t):
    if t >= T:
        print(f"KILL t={t!r}", file=sys.stderr, flush=True)
        os.kill(os.getpid(), signal.SIGKILL)
    _update(self, t)
r.Progress.update = update
from tools.cli import main
sys.exit(main(sys.argv[2:]))
"""


def _hil(*args, **kw):
    return subprocess.run([sys.executable, "-m", "tools.cli", *args], cwd=ROOT, env=ENV, capture_output=True,
                          text=True, **kw)


def _messages(path: Path, out: Path) -> list[tuple[str, int, bytes]]:
    """(topic, log time, payload with the run directory replaced) in file order, by the hil recovery path."""
    return [(ch.topic, m.log_time, bytes(m.data).replace(str(out).encode(), b"OUT")) for ch, m in iter_recovered(path)]


def _covered(topic: str, t_ns: int, data: bytes) -> float:
    """Sim time (s) up to which a message carries data: its log time; for an I/Q buffer the end of its samples."""
    if topic != "/sdr/iq":
        return t_ns / 1e9
    (n,) = struct.unpack_from("<I", data, 0)
    h = json.loads(data[4 : 4 + n])
    return h.get("capture_time", t_ns / 1e9) + h["n_samples"] / h["sample_rate"]


def _plain(path: Path) -> int:
    """Messages the user's path reads: mcap.reader.make_reader(f).iter_messages()."""
    with open(path, "rb") as f:
        return sum(1 for _ in make_reader(f).iter_messages())


def complete_run(out: Path) -> dict:
    """A complete lockstep ``hil run ci_smoke`` into ``out``: its messages per log (:func:`_messages`)."""
    r = _hil("run", "ci_smoke", "--out", str(out), "--quiet", timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return {name: _messages(out / name, out) for name in ("world.mcap", "flight.mcap")}


@pytest.fixture
def reference(ci_smoke_reference):
    return ci_smoke_reference  # tests/conftest.py: one complete run per session, shared with tests/fuzz


def _check_prefix(killed: Path, reference: dict, t_reached: float | None) -> dict:
    figures = {}
    for name in ("world.mcap", "flight.mcap"):
        got, full = _messages(killed / name, killed), reference[name]
        assert got, f"{name}: nothing recovered"
        assert got == full[: len(got)], f"{name}: the recovered messages are not a prefix of the complete run's"
        assert len(got) < len(full)
        last = max(_covered(topic, t, data) for topic, t, data in got)
        if t_reached is not None:
            # world: chunks end every 0.5 s of sim time; flight: every turn is flushed, and the last turn before a
            # capture starting at t saw telemetry up to t - capture_interval (1 s in ci_smoke) - one 20 ms step
            bound = 1.0 if name == "world.mcap" else 1.05
            assert last >= t_reached - bound, f"{name}: recovered up to t={last:.3f} s, the run reached {t_reached}"
        st = scan(killed / name)
        assert not st.complete and st.messages == len(got)
        figures[name] = (len(got), len(full), last)
    return figures


@pytest.mark.slow
@pytest.mark.parametrize("t_kill", [30.0, 70.0])
def test_kill_9_at_a_sim_time_leaves_both_logs_readable(tmp_path, reference, t_kill):
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-c", KILL_AT, str(t_kill), "run", "ci_smoke", "--out", str(out), "--quiet"],
                       cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=300)
    assert r.returncode == -signal.SIGKILL, r.stderr[-2000:]
    t_reached = float(r.stderr.split("KILL t=")[1].split()[0])
    figures = _check_prefix(out, reference, t_reached)
    for name, (n, _, _) in figures.items():  # the plain reader reads all of it (killed between two writes)
        assert scan(out / name).footer and _plain(out / name) == n
    print(f"kill -9 at t={t_reached:.2f} s: " + "; ".join(f"{k}: {n} of {full} messages, up to t={last:.3f} s"
                                                           for k, (n, full, last) in figures.items()))
    if t_kill != 30.0:
        return
    # hil replay says the flight log is truncated, with its own exit status
    rep = _hil("replay", str(out / "flight.mcap"), timeout=300)
    assert rep.returncode == 3, rep.stdout + rep.stderr
    assert "TRUNCATED flight.mcap: no summary (the run was killed?)" in rep.stdout
    assert "matches the record\n" not in rep.stdout and "the log is TRUNCATED" in rep.stdout
    js = json.loads(_hil("replay", str(out / "flight.mcap"), "--json", timeout=300).stdout)
    assert js["truncated"] is True and js["has_result"] is False


@pytest.mark.slow
def test_kill_9_from_outside_mid_run(tmp_path, reference):
    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-m", "tools.cli", "run", "ci_smoke", "--out", str(out), "--quiet"],
                         cwd=ROOT, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # until the world has logged a few seconds of flight
            w = out / "world.mcap"
            if w.exists() and w.stat().st_size > 60_000:
                break
            time.sleep(0.05)
        p.send_signal(signal.SIGKILL)
    finally:
        p.wait(timeout=30)
    figures = _check_prefix(out, reference, None)
    # hil's readers recover the file and say so (world.mcap through tools.worldlog.iter_topic)
    code = ("import sys; from tools.worldlog import iter_topic, log_status; "
            "print(sum(1 for _ in iter_topic(sys.argv[1])), log_status(sys.argv[2]).messages)")
    r = subprocess.run([sys.executable, "-c", code, str(out / "world.mcap"), str(out / "flight.mcap")],
                       cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=60)
    assert r.stdout.split() == [str(figures["world.mcap"][0]), str(figures["flight.mcap"][0])], r.stderr
    for name in ("world.mcap", "flight.mcap"):
        assert f"hil: {name}: no " in r.stderr and f"(the run was killed?): read {figures[name][0]} messages" \
            in r.stderr
    print("kill -9 from outside: " + "; ".join(f"{k}: {n} of {full} messages, up to t={last:.3f} s"
                                               for k, (n, full, last) in figures.items()))


def _children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(x) for x in text.split()]


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc")
def test_onboard_child_dies_with_a_killed_parent(tmp_path):
    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-m", "tools.cli", "run", "ci_smoke", "--out", str(out), "--quiet",
                          "--onboard", "subprocess"], cwd=ROOT, env=ENV, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    child = None
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # onboard fly started and flying
            kids = [k for k in _children(p.pid) if "onboard.cli" in Path(f"/proc/{k}/cmdline").read_text()]
            f = out / "flight.mcap"
            if kids and f.exists() and f.stat().st_size > 200_000:
                child = kids[0]
                break
            time.sleep(0.05)
        assert child is not None, "onboard fly never started"
        p.send_signal(signal.SIGKILL)
    finally:
        p.wait(timeout=30)
    deadline = time.monotonic() + 10
    while _alive(child) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(child), "onboard fly outlived its killed parent"
    # SIGTERM from the kernel: onboard finished its log (summary, /result)
    assert scan(out / "flight.mcap").complete
    assert any(ch.topic == "/result" for ch, _ in iter_recovered(out / "flight.mcap"))


def test_onboard_fly_gives_up_on_an_unreachable_sdr(tmp_path):
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there
    mission = ROOT / "tests" / "data" / "mission.toml"
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "onboard.cli", "fly", "--sdr", f"ip:127.0.0.1:{port}", "--mavlink",
                        f"tcp:127.0.0.1:{port}", "--mission", str(mission), "--sdr-timeout", "1.5",
                        "--log", str(tmp_path / "flight.mcap")],
                       cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert lines[0].startswith(f"onboard fly: cannot start: SDR ip:127.0.0.1:{port}: unreachable after")
    assert time.monotonic() - t0 < 20
    assert not (tmp_path / "flight.mcap").exists()
