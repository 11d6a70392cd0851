"""Signing from the command line and with MAVProxy: `hil sitl --signing-key`, `hil run --signing-key`, and MAVProxy's
own `signing key PASSPHRASE` in front of a signed vehicle (docs/rehearsal.md, "Signed links")."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

M = mavutil.mavlink
ROOT = Path(__file__).resolve().parents[2]
PASSPHRASE = "field-team-2026"


def _mavproxy() -> str | None:
    exe = shutil.which("mavproxy.py") or str(Path(sys.executable).with_name("mavproxy.py"))
    return exe if Path(exe).is_file() else None


@pytest.mark.parametrize("cmd", [["sitl", "--home", "45.4642,9.19,120", "--port", "0", "--duration", "1"],
                                 ["run", "ci_smoke", "--quiet"]])
def test_a_bad_key_file_is_named_and_refused(tmp_path, cmd):
    key = tmp_path / "team.key"
    key.write_text("two words\n")
    r = subprocess.run([sys.executable, "-m", "tools.cli", *cmd, "--signing-key", str(key)]
                       + (["--out", str(tmp_path / "run")] if cmd[0] == "run" else []),
                       capture_output=True, text=True, timeout=120, cwd=ROOT, env=dict(os.environ, JSBSIM_DEBUG="0"))
    assert r.returncode == 2, r.stderr
    assert f"signing key {key}: expected one word" in r.stderr


@pytest.mark.slow
@pytest.mark.external
@pytest.mark.skipif(_mavproxy() is None, reason="MAVProxy not installed (pip install --no-deps MAVProxy)")
def test_mavproxy_with_the_team_passphrase_commands_a_signed_vehicle(tmp_path):
    """The vehicle keyed from a passphrase file; MAVProxy headless with 'signing key PASSPHRASE' on its master link
    signs what an unsigned ground station behind it (QGroundControl on loopback) sends: its PARAM_SET and arming
    reach the vehicle, and what it hears from the vehicle carries the team key's signature."""
    from sitl.clock import SimClock
    from sitl.mavlink_signing import load_signing_key
    from sitl.sensors import SensorConfig
    from sitl.vehicle import SitlVehicle

    (tmp_path / "team.key").write_text(PASSPHRASE + "\n")
    key = load_signing_key(tmp_path / "team.key")
    v = SitlVehicle((45.4642, 9.19, 120.0), np.random.default_rng(2), tcp_port=None, signing_key=key,
                    links=[("tcpin:127.0.0.1:0", "gcs")], sensors=SensorConfig(fix_time_s=1.0, ekf_ready_s=3.0))
    (_, _, (_, gcs_port)), = v.endpoint.link_addresses
    stop = threading.Event()
    clock = SimClock(speedup=1.0)

    def fly():
        while not stop.is_set():
            v.advance_to(clock.next_tick())

    flyer = threading.Thread(target=fly, daemon=True)
    flyer.start()
    client = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=250, source_component=190,
                                        dialect="ardupilotmega", autoreconnect=False)
    # the client only checks signatures (it has the key, sends unsigned): what reaches it was signed by the vehicle
    client.setup_signing(key, sign_outgoing=False, allow_unsigned_callback=lambda mav, msg_id: True)
    port = client.port.getsockname()[1]
    proxy = subprocess.Popen([sys.executable, _mavproxy(), f"--master=tcp:127.0.0.1:{gcs_port}",
                              f"--out=udp:127.0.0.1:{port}", "--non-interactive", "--daemon",
                              f"--state-basedir={tmp_path}", "--source-system=251",
                              f"--cmd=signing key {PASSPHRASE}"],
                             cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             stdin=subprocess.DEVNULL)
    got_param = armed = False
    heartbeats = []
    try:
        deadline = time.monotonic() + 60
        next_hb = 0.0
        while time.monotonic() < deadline and not (got_param and armed):
            if heartbeats and time.monotonic() >= next_hb:
                client.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                client.mav.param_set_send(1, 1, b"WPNAV_SPEED", 350.0, M.MAV_PARAM_TYPE_REAL32)
                if v.time > 4.0 and not armed:
                    client.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0)
                    client.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
                next_hb = time.monotonic() + 1.0
            m = client.recv_match(blocking=True, timeout=0.1)
            if m is None:
                continue
            if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                heartbeats.append(m)
                armed = armed or bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            if m.get_type() == "PARAM_VALUE" and m.param_id == "WPNAV_SPEED" and m.param_value == 350.0:
                got_param = True
        assert proxy.poll() is None, "MAVProxy exited"
    finally:
        proxy.terminate()
        try:
            proxy.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proxy.kill()
            proxy.wait()
        client.close()
        stop.set()
        flyer.join(timeout=5)
        v.close()
    st = v.endpoint.signing.stats
    assert got_param and armed and v.params["WPNAV_SPEED"] == 350.0
    assert heartbeats and all(m._signed for m in heartbeats)
    assert st["signed_in"] > 5 and st["bad_signature"] == 0


def test_links_beyond_loopback_warn_alike_and_a_udp_out_is_not_on_every_interface():
    from sitl.mavlink_transport import UdpOut, exposure, parse_link_url

    w = exposure(parse_link_url("tcpin:0.0.0.0:5760"))
    assert w.startswith("tcpin:0.0.0.0:5760: the vehicle is exposed on 0.0.0.0:5760 (not loopback); anyone on that "
                        "network can reach it")  # the words of hil pluto-server's warning
    assert "exposed to 192.0.2.7:14550 (not loopback)" in exposure(parse_link_url("udp:192.0.2.7:14550"))
    out = UdpOut(parse_link_url("udp:192.0.2.7:14550"), "gcs")  # TEST-NET-1
    try:
        assert out.sock.getsockname()[0] != "0.0.0.0" or out.peers[out.target].send(b"x") is False
    finally:
        out.close()
