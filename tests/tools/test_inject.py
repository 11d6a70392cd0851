"""The control socket and `hil inject`: the line protocol, garbage and disconnects, permissions, clear CLI errors,
and a live injection into a real-time ci_smoke run (subprocess) that shows in summary.json and world.mcap."""

from __future__ import annotations

import json
import os
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from tests.tools.test_faults import FakeVehicle
from tools import cmd_inject, control, worldlog
from tools import scenario as sc
from tools.events import EventBus
from tools.fault_scheduler import FaultScheduler, WorldSinks


@pytest.fixture
def served(tmp_path):
    bus = EventBus()
    got = []
    bus.subscribe(got.append, inline=True)
    v = FakeVehicle()
    clock = SimpleNamespace(t=12.5)
    v.time = 12.5
    s = sc.load("ci_smoke")
    w = SimpleNamespace(scenario=s, vehicle=v, scene=None, pluto=None, relay=None)
    sched = FaultScheduler(bus, WorldSinks(w), lambda: clock.t, tuple(u.id for u in s.ues))
    srv = control.ControlServer(tmp_path, sched, bus).start()
    yield SimpleNamespace(dir=tmp_path, sched=sched, srv=srv, got=got, vehicle=v, clock=clock)
    srv.stop()


def _lines(sock: socket.socket, n: int) -> list[dict]:
    buf = b""
    while buf.count(b"\n") < n:
        chunk = sock.recv(65536)
        if not chunk:
            break
        buf += chunk
    return [json.loads(x) for x in buf.splitlines()[:n]]


def test_socket_is_private_and_removed(served):
    path = control.socket_path(served.dir)
    mode = stat.S_IMODE(os.stat(path).st_mode)
    assert stat.S_ISSOCK(os.stat(path).st_mode) and mode == 0o600
    served.srv.stop()
    assert not path.exists()


def test_protocol_inject_list_status(served):
    r = control.request(served.dir, {"fault": "gnss_loss", "duration_s": 30})
    assert r["ok"] and r["event"]["start_s"] == 12.5 and r["event"]["source"] == "inject"
    served.sched.due(12.5)
    assert (12.5, "SIM_GPS1_ENABLE", 0.0) in served.vehicle.log
    r = control.request(served.dir, {"fault": "wind", "speed_ms": "9", "direction_deg": 270})
    assert r["ok"] and r["event"]["params"]["speed_ms"] == 9.0
    assert [f["fault"] for f in control.request(served.dir, {"cmd": "list"})["faults"]][0] == "gnss_loss"
    st = control.request(served.dir, {"cmd": "status"})
    assert st["t_sim"] == 12.5 and [a["fault"] for a in st["active"]] == ["gnss_loss"]
    assert [a["fault"] for a in st["scheduled"]] == ["wind"]


def test_garbage_and_errors_get_replies_and_the_server_lives(served):
    with control.connect(served.dir) as s:
        s.sendall(b"\xff\xfe\x00garbage\n{not json\n[1, 2]\n{\"fault\": \"gnss_loss\", \"duration_s\": -1}\n"
                  b"{\"fault\": \"nope\"}\n{\"cmd\": \"dance\"}\nstatus\n")
        replies = _lines(s, 7)
    assert [r["ok"] for r in replies] == [False] * 6 + [True]
    assert "UTF-8" in replies[0]["error"] and "not JSON" in replies[1]["error"]
    assert "object" in replies[2]["error"] and "duration_s" in replies[3]["error"]
    assert "unknown fault 'nope'" in replies[4]["error"] and "unknown cmd" in replies[5]["error"]
    with control.connect(served.dir) as s:  # a client vanishing mid-line
        s.sendall(b'{"fault": "gnss')
    with control.connect(served.dir) as s:  # an over-long line
        s.sendall(b"x" * (control.MAX_LINE + 10))
        assert "longer" in _lines(s, 1)[0]["error"]
    assert control.request(served.dir, {"cmd": "status"})["ok"]


def test_cli_errors_exit_2(served, tmp_path, capsys):
    assert cmd_inject.main([str(tmp_path / "nowhere"), "gnss_loss"]) == 2
    assert "no run directory" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert cmd_inject.main([str(empty), "gnss_loss"]) == 2
    assert "no run is live" in capsys.readouterr().err
    assert cmd_inject.main([str(served.dir), "gnss_lost"]) == 2
    assert "unknown fault 'gnss_lost'" in capsys.readouterr().err
    assert cmd_inject.main([str(served.dir), "wind", "speed_ms=fast"]) == 2
    assert "speed_ms: must be a number" in capsys.readouterr().err
    assert cmd_inject.main([str(served.dir), "wind", "speed_ms"]) == 2
    assert "key=value" in capsys.readouterr().err
    assert cmd_inject.main([str(served.dir), "motor", "motor=2", "thrust=0.5", "--duration", "3"]) == 0
    assert "motor starts at sim time 12.5 s for 3 s" in capsys.readouterr().out
    assert cmd_inject.main([str(served.dir), "--list"]) == 0
    assert "usb_disconnect" in capsys.readouterr().out


def test_long_run_dir_paths_still_work(tmp_path):
    deep = tmp_path / ("d" * 60) / ("e" * 60)
    deep.mkdir(parents=True)
    sched = SimpleNamespace(status=lambda: {"t_sim": 1.0, "active": [], "scheduled": []})
    with control.ControlServer(deep, sched):
        assert control.request(deep, {"cmd": "status"})["t_sim"] == 1.0


@pytest.mark.slow
def test_hil_inject_into_a_realtime_run(tmp_path):
    scen = tmp_path / "short.toml"
    scen.write_text('extends = "ci_smoke"\nname = "short"\ntime_limit_s = 40.0\n')
    out = tmp_path / "run"
    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ, JSBSIM_DEBUG="0")
    run = subprocess.Popen([sys.executable, "-m", "tools.cli", "run", str(scen), "--out", str(out), "--clock",
                            "realtime", "--speedup", "4", "--quiet"], cwd=root, env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        sock = control.socket_path(out)
        deadline = time.monotonic() + 60
        while not sock.exists():
            assert run.poll() is None, run.communicate()
            assert time.monotonic() < deadline, "no control socket"
            time.sleep(0.1)
        time.sleep(1.0)
        with control.connect(out) as s:  # garbage first: the run must not mind
            s.sendall(b"\x00\x01\x02 junk\n")
            assert not _lines(s, 1)[0]["ok"]
        cli = [sys.executable, "-m", "tools.cli", "inject", str(out)]
        p = subprocess.run([*cli, "ue_silent", "ue=UE2", "--duration", "6"], cwd=root, env=env,
                           capture_output=True, text=True, timeout=30)
        assert p.returncode == 0, p.stderr
        start = float(p.stdout.split("sim time ")[1].split()[0])
        p = subprocess.run([*cli, "ue_silent", "ue=UE9"], cwd=root, env=env, capture_output=True, text=True,
                           timeout=30)
        assert p.returncode == 2 and "no UE 'UE9'" in p.stderr
        stdout, stderr = run.communicate(timeout=120)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    assert not sock.exists()
    summary = json.loads((out / "summary.json").read_text())
    tl = [(e["kind"], e["name"], e["source"]) for e in summary["timeline"]]
    assert ("fault_start", "ue_silent", "inject") in tl and ("fault_end", "ue_silent", "inject") in tl
    ev = [m for _, _, m in worldlog.iter_topic(out / "world.mcap", "/events")]
    starts = [m for m in ev if m["kind"] == "fault_start"]
    assert starts and starts[0]["name"] == "ue_silent" and abs(starts[0]["t"] - start) < 0.5
    ends = [m for m in ev if m["kind"] == "fault_end"]
    assert ends and ends[0]["t"] == pytest.approx(starts[0]["t"] + 6.0)
