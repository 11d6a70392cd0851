"""Rehearsal with the team's own ground stations (issue #13): stock clients beside a real-time mission.

- A pymavlink client behaving as QGroundControl on UDP (``udpin``, GCS HEARTBEAT at 1 Hz of *wall* time, system
  255) at speed-ups 1, 4 and 10 with the GCS failsafe on (FS_GCS_ENABLE 1, FS_GCS_TIMEOUT 5 s as ArduCopter's
  default): the link timeout counts wall seconds in real time, so no GCS failsafe at any speed-up.
- The same ground station going silent: "GCS Failsafe" → RTL within the timeout, and the mission ends its search.
- MAVSDK as the operator's ground station: it takes over (Hold → BRAKE) mid-mission, the mission pauses and
  sends nothing; an explicit MAV_CMD_DO_PAUSE_CONTINUE to the onboard computer hands back; the mission completes.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from tools import runner  # noqa: E402

M = mavutil.mavlink
ROOT = Path(__file__).resolve().parents[2]
pytestmark = [pytest.mark.slow, pytest.mark.external]

FS_GCS_SCENARIO = """extends = "ci_smoke"
name = "ci_smoke_fs_gcs"
[uav.params]
FS_GCS_ENABLE = 1
"""


class Qgc(threading.Thread):
    """QGroundControl as it behaves on a UDP link: listens (udpin), a GCS HEARTBEAT every wall second once it has
    heard the vehicle, asks for the streams, reads everything; STATUSTEXT and modes are kept."""

    def __init__(self):
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190,
                                               dialect="ardupilotmega")
        self.port = self.conn.port.getsockname()[1]
        self.stop_event = threading.Event()
        self.silent = threading.Event()  # stop sending heartbeats (the link to it "dies" one way)
        self.texts: list[tuple[float, int, int, str]] = []  # (wall, compid, severity, text)
        self.modes: list[tuple[float, int]] = []
        self.heard = 0

    def run(self) -> None:
        next_hb, asked = 0.0, False
        while not self.stop_event.is_set():
            now = time.monotonic()
            if self.heard and now >= next_hb and not self.silent.is_set():
                self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                if not asked:
                    self.conn.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_ALL, 4, 1)
                    asked = True
                next_hb = now + 1.0
            m = self.conn.recv_match(blocking=True, timeout=0.05)
            if m is None or m.get_type() == "BAD_DATA":
                continue
            self.heard += 1
            if m.get_type() == "STATUSTEXT":
                self.texts.append((now, m.get_srcComponent(), m.severity, m.text))
            elif m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                if not self.modes or self.modes[-1][1] != m.custom_mode:
                    self.modes.append((now, m.custom_mode))

    def close(self) -> None:
        self.stop_event.set()
        self.join(timeout=5)
        self.conn.close()

    def has_text(self, prefix: str) -> bool:
        return any(t[3].startswith(prefix) for t in self.texts)


def _hil_run(args: list[str], out: Path) -> subprocess.Popen:
    env = dict(os.environ, JSBSIM_DEBUG="0", PYTHONUNBUFFERED="1")
    err = open(out.parent / "stderr.txt", "wb")  # noqa: SIM115 - the child owns it
    return subprocess.Popen([sys.executable, "-m", "tools.cli", "run", *args, "--out", str(out), "--quiet"],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err, env=env)


def _finish(proc: subprocess.Popen, timeout: float) -> int:
    try:
        return proc.wait(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _scenario(tmp_path: Path) -> Path:
    p = tmp_path / "ci_smoke_fs_gcs.toml"
    p.write_text(FS_GCS_SCENARIO)
    return p


@pytest.mark.parametrize("speedup", [1, 4, 10])
def test_qgc_heartbeat_at_1hz_keeps_the_gcs_failsafe_quiet_at_any_speedup(tmp_path, speedup):
    qgc = Qgc()
    out = tmp_path / "run"
    proc = _hil_run([str(_scenario(tmp_path)), "--clock", "realtime", "--speedup", str(speedup), "--gcs",
                     f"udp:127.0.0.1:{qgc.port}"], out)
    qgc.start()
    try:
        if speedup < 10:  # the whole mission is 3 min of wall time at 1, 45 s at 4: 20 s of it (4-16 GCS failsafe
            time.sleep(20.0)  # timeouts of FS_GCS_TIMEOUT 5 s wall), then SIGTERM; at 10 it flies to the end
            assert proc.poll() is None
            proc.send_signal(signal.SIGTERM)
            rc = _finish(proc, 60)
            assert rc == 128 + signal.SIGTERM
        else:
            rc = _finish(proc, 300)
            # landed at the end (completed, 0, or partial, 3: whether both UEs were found in real time on a loaded
            # machine is not this test's concern; an aborted mission, 4, would be the failsafe)
            assert rc in (runner.EXIT_CODES["completed"], runner.EXIT_CODES["partial"]), \
                (out.parent / "stderr.txt").read_text()[-2000:]
    finally:
        qgc.close()
    s = json.loads((out / "summary.json").read_text())
    assert qgc.heard > 100 and any(c == 191 for _, c, _, _ in qgc.texts), qgc.texts[:5]  # the mission's own texts
    assert not qgc.has_text("GCS Failsafe"), [t for t in qgc.texts if t[1] == 1]
    if speedup == 10:
        assert s["completed"] and s["phase"] == "DONE" and s["reason"] == "complete", (s["phase"], s["reason"])
    else:
        assert s["sim_time_s"] > 10.0 * speedup and s["interrupted"] == "SIGTERM"


def test_a_silent_ground_station_triggers_the_gcs_failsafe_rtl(tmp_path):
    qgc = Qgc()
    out = tmp_path / "run"
    proc = _hil_run([str(_scenario(tmp_path)), "--clock", "realtime", "--speedup", "4", "--gcs",
                     f"udp:127.0.0.1:{qgc.port}"], out)
    qgc.start()
    try:
        # in the air: the mission's "SRS: ..." phase texts reach the ground station through the router
        end = time.monotonic() + 120
        while time.monotonic() < end and not any("PERIMETER" in t[3].upper() for t in qgc.texts if t[1] == 191):
            time.sleep(0.2)
        t_silent = time.monotonic()
        qgc.silent.set()
        rc = _finish(proc, 300)
    finally:
        qgc.close()
    fs = [t for t in qgc.texts if t[3].startswith("GCS Failsafe") and t[0] >= t_silent]
    assert fs, [t for t in qgc.texts if t[1] == 1]
    # FS_GCS_TIMEOUT 5 s of wall time (the 10 Hz check and a heartbeat period on top)
    assert 4.0 <= fs[0][0] - t_silent <= 8.0, fs[0][0] - t_silent
    assert any(mode == 6 for t, mode in qgc.modes if t >= t_silent)  # RTL
    s = json.loads((out / "summary.json").read_text())
    assert rc in (0, 1) and s["phase"] == "DONE" and "RTL" in s["reason"], (rc, s["phase"], s["reason"])


def test_mavsdk_takes_over_and_an_explicit_resume_hands_back(tmp_path):
    mavsdk = pytest.importorskip("mavsdk")
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.telemetry import Telemetry

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        tcp_port = s.getsockname()[1]
    out = tmp_path / "run"
    proc = _hil_run(["ci_smoke", "--clock", "realtime", "--speedup", "4", "--gcs", f"udp:127.0.0.1:{port}",
                     "--gcs", f"tcpin:127.0.0.1:{tcp_port}"], out)
    drone = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        assert int(drone.add_any_connection(f"udpin://127.0.0.1:{port}")) == 0
        system = drone.first_autopilot(30.0)
        assert system is not None and mavsdk is not None
        tel, act = Telemetry(system), Action(system)
        # ArduCopter streams nothing to a port until asked (every SRn_/MAVn_ rate defaults to 0): MAVSDK's user asks
        # for what it reads, as with a real ArduCopter (MAV_CMD_SET_MESSAGE_INTERVAL)
        tel.set_rate_position(4.0)
        tel.set_rate_in_air(2.0)
        end = time.monotonic() + 120
        while time.monotonic() < end and not (tel.armed() and tel.position().relative_altitude_m > 20.0):
            time.sleep(0.2)
        assert tel.in_air()
        act.hold()  # MAVSDK on ArduCopter: BRAKE (custom mode 17), which it shows as HOLD
        end = time.monotonic() + 10
        while time.monotonic() < end and tel.flight_mode().name != "HOLD":
            time.sleep(0.1)
        assert tel.flight_mode().name == "HOLD", tel.flight_mode()
        time.sleep(5.0)  # 20 s of sim: the mission is paused and must not take the vehicle back
        assert tel.flight_mode().name == "HOLD"
        # the explicit hand-back: MAV_CMD_DO_PAUSE_CONTINUE(1) to the onboard computer, from another ground station
        # (MAVSDK's own API has no command for a companion computer)
        gcs = mavutil.mavlink_connection(f"tcp:127.0.0.1:{tcp_port}", source_system=254, source_component=190)
        try:
            gcs.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            gcs.mav.command_long_send(1, 191, M.MAV_CMD_DO_PAUSE_CONTINUE, 0, 1, 0, 0, 0, 0, 0, 0)
        finally:
            gcs.close()
        rc = _finish(proc, 300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        del drone
    s = json.loads((out / "summary.json").read_text())
    assert rc == runner.EXIT_CODES[s["outcome"]] and s["outcome"] in ("completed", "partial")
    assert s["completed"] and s["reason"] == "complete", (rc, s["phase"], s["reason"], s["note"])
    ops = [e for e in s["timeline"] if e["kind"] == "operator" and e["source"] == "gcs"]
    assert any(e["name"] == "set_mode" and e["detail"].get("mode") == "BRAKE" for e in ops), ops
    onboard = [e for e in s["timeline"] if e["source"] == "onboard"]
    kinds = [(e["kind"], e["name"]) for e in onboard]
    assert any("pause" in str(k) for k in kinds) and any("resume" in str(k) for k in kinds), kinds
