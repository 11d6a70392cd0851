"""The view's HTTP server and state without a browser: routes, errors for malformed requests, the SSE stream."""

from __future__ import annotations

import http.client
import json
import math
import socket
import time

import pytest

from tools.view_server import ViewServer
from tools.view_state import CHI2_95, ViewState, ellipse95, scene, ue_entries


@pytest.fixture(scope="module")
def sc():
    from tools import scenario

    return scenario.load("ci_smoke")


@pytest.fixture()
def server(sc):
    state = ViewState(scene(sc))
    srv = ViewServer(state.scene, state=state).start()
    yield srv, state
    srv.stop()


def _req(srv, method, path, body=None, headers=None):
    host, port = srv.httpd.server_address[:2]
    c = http.client.HTTPConnection(host, port, timeout=5)
    c.request(method, path, body=body, headers=headers or {})
    r = c.getresponse()
    data = r.read()
    c.close()
    return r.status, data


def _raw(srv, data: bytes) -> bytes:
    with socket.create_connection(srv.httpd.server_address[:2], timeout=5) as s:
        s.sendall(data)
        s.shutdown(socket.SHUT_WR)
        out = b""
        while chunk := s.recv(4096):
            out += chunk
    return out


def test_ellipse95_axes_and_angle():
    e = ellipse95([[4.0, 0.0], [0.0, 1.0]])
    assert e["a"] == pytest.approx(math.sqrt(CHI2_95 * 4)) and e["b"] == pytest.approx(math.sqrt(CHI2_95))
    assert abs(math.sin(math.radians(e["angle_deg"]))) < 1e-9  # major axis along east
    e = ellipse95([[1.0, 0.0, 0.0], [0.0, 9.0, 0.0], [0.0, 0.0, 1.0]])  # a 3×3 (LocationFix) covariance
    assert abs(math.cos(math.radians(e["angle_deg"]))) < 1e-9 and e["a"] == pytest.approx(math.sqrt(CHI2_95 * 9))
    assert ellipse95(None) is None and ellipse95([[float("nan"), 0], [0, 1]]) is None and ellipse95("x") is None


def test_scene_in_scenario_enu(sc):
    s = scene(sc)
    assert len(s["area"]) >= 4 and s["home"] == [-25.0, -18.0, 0.0]
    xs = [p[0] for p in s["area"]]
    assert max(xs) - min(xs) == pytest.approx(60.0, abs=0.5)  # ci_smoke: 60 m × 40 m
    assert 0 <= s["gnb"]["bearing_deg"] < 360 and {u["id"] for u in s["ues"]} == {"UE1", "UE2"}
    assert "gnss_loss" in {f["fault"] for f in s["faults"]}


def test_ue_entries_both_formats(sc):
    from tools.view_state import enu_mapper, mission_origin

    to_enu = enu_mapper(sc)
    o = mission_origin(sc)
    gcs = [{"id": "UE1", "found": True, "n": 7, "mean_shift": {"east": 1.0, "north": 2.0, "lat": None, "lon": None},
            "path_loss": None, "cov": None}]
    log = [{"ue_id": "UE2", "found": False, "n_measurements": 3, "mean_shift": None,
            "path_loss": {"east": 0.0, "north": 0.0}, "cov": [[1, 0], [0, 1]]}]
    a, b = ue_entries(gcs + log + ["junk"], to_enu)
    assert a["id"] == "UE1" and a["n"] == 7 and a["mean_shift"] == pytest.approx([1.0 + o[0], 2.0 + o[1]])
    assert b["n"] == 3 and b["path_loss"] == pytest.approx([o[0], o[1]]) and b["ellipse"]["a"] > 0


def test_routes_and_errors(server):
    srv, state = server
    assert srv.url.startswith("http://127.0.0.1:")
    st, body = _req(srv, "GET", "/")
    assert st == 200 and b"view.js" in body
    assert _req(srv, "GET", "/view.js")[0] == 200
    assert json.loads(_req(srv, "GET", "/api/scene")[1])["name"] == "ci_smoke"
    assert json.loads(_req(srv, "GET", "/api/mode")[1]) == {"mode": "live"}
    assert _req(srv, "GET", "/nope")[0] == 404
    assert _req(srv, "GET", "/api/recording")[0] == 404
    assert _req(srv, "PUT", "/api/command", b"{}")[0] == 405
    assert _req(srv, "GET", "/api/command")[0] == 405
    st, body = _req(srv, "POST", "/api/command", b"not json", {"Content-Type": "application/json"})
    assert st == 400 and json.loads(body)["ok"] is False
    assert _req(srv, "POST", "/api/command", b"[1]")[0] == 400
    assert _req(srv, "POST", "/api/command", b'{"action": 3}')[0] == 400
    assert _req(srv, "POST", "/api/command", b'{"action": "rtl"}')[0] == 503  # no ground-station link here
    assert _req(srv, "POST", "/api/fault", b'{"fault": "gnss_loss"}')[0] == 503  # no control socket here
    assert _req(srv, "POST", "/api/command", b"{}", {"Content-Length": "99999999"})[0] == 413
    # malformed at the HTTP level: a request line that is not one, a bad version, binary, no Content-Length
    assert b"400" in _raw(srv, b"GARBAGE\r\n\r\n")  # one word: HTTP/0.9 style, the error page without a header
    assert b"Error code: 400" in _raw(srv, b"GET / HTTP/9.x\r\n\r\n")
    assert b"505" in _raw(srv, b"GET / HTTP/2.0\r\n\r\n")
    assert _raw(srv, b"BREW /pot HTTP/1.1\r\n\r\n").startswith(b"HTTP/1.1 501")
    _raw(srv, bytes(range(256)) * 8)
    assert b"411" in _raw(srv, b"POST /api/command HTTP/1.1\r\nHost: x\r\n\r\n")[:40]
    assert b"400" in _raw(srv, b"POST /api/command HTTP/1.1\r\nContent-Length: -5\r\n\r\n")[:40]
    st, body = _req(srv, "GET", "/api/state")  # still serving
    assert st == 200 and json.loads(body)["type"] == "state"


def test_stream_sends_changes(server):
    srv, state = server
    host, port = srv.httpd.server_address[:2]
    s = socket.create_connection((host, port), timeout=5)
    s.sendall(b"GET /api/stream HTTP/1.1\r\nHost: x\r\n\r\n")
    f = s.makefile("rb")

    def next_state():
        while True:
            line = f.readline()
            assert line, "stream closed"
            if line.startswith(b"data: "):
                return json.loads(line[6:])

    first = next_state()
    assert first["reset"] is True and first["track"] == []
    state.update(uav={"t": 1.0, "east": 3.0, "north": 4.0, "up": 10.0, "yaw_deg": 90.0, "speed": 1.0,
                      "on_ground": False}, status={"sim_t": 1.0, "phase": "TAKEOFF"})
    state.add_event({"t": 1.0, "kind": "fault_start", "name": "gnss_loss", "source": "inject", "detail": {}})
    t0 = time.monotonic()
    got = next_state()
    while not got["events"]:
        got = next_state()
    assert time.monotonic() - t0 < 2.0
    assert got["reset"] is False and got["uav"]["east"] == 3.0 and got["track"][-1][1:] == [3.0, 4.0]
    assert got["events"][-1]["name"] == "gnss_loss" and got["status"]["phase"] == "TAKEOFF"
    s.close()
    assert _req(srv, "GET", "/api/state")[0] == 200
