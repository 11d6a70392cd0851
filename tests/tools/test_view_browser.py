"""The operator view in a real browser (Debian's chromium driven by playwright): what a person sees.

One real-time ci_smoke run at ``--speedup 10`` serves the live tests (the UAV marker moves, the truth layer is
hidden by default, a fault button lands in the timeline, RTL makes the vehicle's mode RTL read back over MAVLink,
the update rate and latency); the run it leaves behind serves ``hil view`` (the slider puts the UAV where
world.mcap says) and ``hil debrief``. Each test saves a screenshot in its tmp dir.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tools.view_playback import find_browser

BROWSER = find_browser()
try:
    from playwright.sync_api import sync_playwright
except ImportError:  # pragma: no cover
    sync_playwright = None

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(sync_playwright is None, reason="playwright is not installed (pip install playwright)"),
    pytest.mark.skipif(BROWSER is None, reason="no Chromium found (apt install chromium, or $LAWN_HIL_CHROMIUM)"),
]
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def browser():
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=BROWSER, args=["--no-sandbox"])
        yield b
        b.close()


@pytest.fixture()
def page(browser, tmp_path):
    pg = browser.new_page(viewport={"width": 1400, "height": 900})
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    yield pg
    pg.screenshot(path=str(tmp_path / "page.png"))
    pg.close()
    assert not errors, errors


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """A realtime ci_smoke run with its live page: (process, view URL, ground-station port, run dir)."""
    out = tmp_path_factory.mktemp("view-run") / "run"
    cmd = [sys.executable, "-m", "tools.cli", "run", "ci_smoke", "--clock", "realtime", "--speedup", "10",
           "--gcs", "tcpin:127.0.0.1:0", "--view-port", "0", "--out", str(out), "--quiet"]
    env = dict(os.environ, JSBSIM_DEBUG="0")
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    lines: list[str] = []
    url = port = None
    end = time.monotonic() + 90
    while time.monotonic() < end and url is None:
        line = proc.stderr.readline()
        if not line:
            break
        lines.append(line)
        m = re.search(r"ground-station link tcpin:127\.0\.0\.1:(\d+)", line)
        port = int(m.group(1)) if m else port
        m = re.search(r"live view (http://\S+)", line)
        url = m.group(1) if m else url
    assert url and port, "".join(lines)
    threading.Thread(target=proc.stderr.read, daemon=True).start()  # keep draining
    yield proc, url, port, out
    if proc.poll() is None:
        proc.terminate()
        proc.wait(timeout=30)


def _uav(pg):
    return pg.evaluate("() => { const u = document.getElementById('uav'); "
                       "return u.style.display === 'none' ? null : [Number(u.dataset.east), Number(u.dataset.north), "
                       "Number(u.dataset.t)]; }")


def test_live_page(live_run, page, tmp_path):
    """Marker moves, truth hidden by default, ≥ 5 Hz updates, a fault in the timeline, RTL read back over MAVLink;
    the update latency (server state time → drawn) is measured and written to the tmp dir."""
    from pymavlink import mavutil

    proc, url, port, out = live_run
    page.goto(url)
    page.wait_for_function("() => document.getElementById('conn').textContent === 'live'", timeout=30_000)
    # truth layer off by default: a blind rehearsal
    assert not page.locator("#layer-truth").is_checked()
    assert not page.locator("#l-truth").is_visible()
    page.wait_for_function("() => document.getElementById('uav').dataset.t > 0", timeout=60_000)
    # the marker moves once the UAV flies
    home = page.evaluate("() => fetch('api/scene').then(r => r.json()).then(s => s.home)")
    page.wait_for_function(f"() => Math.hypot(document.getElementById('uav').dataset.east - ({home[0]}), "
                           f"document.getElementById('uav').dataset.north - ({home[1]})) > 3", timeout=90_000)
    a = _uav(page)
    n0 = page.evaluate("() => viewStats.updates")
    time.sleep(2.0)
    b = _uav(page)
    n1 = page.evaluate("() => viewStats.updates")
    assert b[2] > a[2] and (a[0], a[1]) != (b[0], b[1]), (a, b)
    assert (n1 - n0) / 2.0 >= 5.0, f"{(n1 - n0) / 2.0} updates/s"
    page.screenshot(path=str(tmp_path / "flying.png"))
    # the truth layer when asked: the true UE markers appear
    page.locator("#layer-truth").check()
    assert page.locator("#l-truth").is_visible() and page.locator("#l-truth .truth-ue").count() == 2
    page.locator("#layer-truth").uncheck()
    # per UE, its γ map as a layer: onboard's telemetry carries it; the cells appear once the UE is measured
    page.wait_for_selector("#gamma-ue option[value='UE1']", state="attached", timeout=60_000)
    page.select_option("#gamma-ue", "UE1")
    page.wait_for_function("() => document.querySelectorAll('#l-gamma rect.gamma-cell').length > 3", timeout=30_000)
    assert "UE1" in page.locator("#gamma-legend").inner_text()
    page.screenshot(path=str(tmp_path / "gamma.png"))
    # a fault button: through the control socket onto the event stream, into the timeline
    page.select_option("#fault-name", "gnss_glitch")
    page.fill("#fault-duration", "5")
    page.fill("#fault-params", "north_m=0.5")
    page.click("#btn-fault")
    page.wait_for_selector("#timeline-list li[data-kind='fault_start'][data-name='gnss_glitch']", timeout=15_000)
    assert "scheduled" in page.locator("#reply").inner_text()
    # RTL: the same SET_MODE a ground station sends; the test's own ground station reads the mode back
    gcs = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=254, dialect="ardupilotmega")
    try:
        page.click("#btn-rtl")
        page.wait_for_function("() => document.getElementById('reply').textContent === 'sent rtl'", timeout=10_000)
        end, mode = time.monotonic() + 20, None
        while time.monotonic() < end and mode != "RTL":
            m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
            if m is not None and m.get_srcComponent() == 1:
                mode = mavutil.mode_mapping_acm.get(int(m.custom_mode))
        assert mode == "RTL"
    finally:
        gcs.close()
    page.wait_for_function("() => document.getElementById('st-mav').textContent.startsWith('RTL')",
                           timeout=10_000)
    page.wait_for_selector("#timeline-list li[data-kind='mode'][data-name='RTL']", timeout=10_000)
    stats = page.evaluate("() => ({all: viewStats.latencies, server: viewStats.server, transit: viewStats.transit})")
    page.screenshot(path=str(tmp_path / "rtl.png"))

    def pct(v, q):
        v = sorted(v)
        return v[min(len(v) - 1, int(q * len(v)))] if v else None

    fig = {k: {"n": len(v), "p50_ms": pct(v, 0.5), "p99_ms": pct(v, 0.99), "max_ms": max(v) if v else None}
           for k, v in stats.items()}
    (tmp_path / "latency.json").write_text(json.dumps(fig, indent=1))
    print("view update latency:", json.dumps(fig))
    assert fig["all"]["n"] >= 20 and fig["all"]["p50_ms"] < 1000  # generous: 2 shared cores, a 10× real-time run
    # the run ends (operator RTL ends the search): the page says so
    assert proc.wait(timeout=120) in (0, 1)
    page.wait_for_function("() => /run ended/.test(document.getElementById('conn').textContent)", timeout=10_000)


def test_playback_slider(live_run, page, tmp_path):
    """``hil view``: the slider at t draws the UAV where world.mcap's /uav/state says it was at t."""
    from tools.view_playback import recording
    from tools.view_server import ViewServer
    from tools.worldlog import iter_topic

    proc, _, _, out = live_run
    if proc.poll() is None:
        proc.wait(timeout=120)
    rows = [m for _, _, m in iter_topic(out / "world.mcap", "/uav/state")]
    rec = recording(out)
    srv = ViewServer(rec["scene"], recording=rec).start()
    try:
        page.goto(srv.url)
        page.wait_for_function("() => document.getElementById('conn').textContent === 'playback'")
        for frac in (0.3, 0.6):
            t = round(rows[int(frac * len(rows))]["t"] + 0.05, 1)
            page.locator("#slider").fill(str(t))
            want = [r for r in rows if r["t"] <= t + 1e-9][-1]
            e, n, tu = _uav(page)
            assert tu == pytest.approx(want["t"], abs=1e-3)
            assert (e, n) == (pytest.approx(want["east"], abs=0.01), pytest.approx(want["north"], abs=0.01))
            assert page.locator("#pb-time").inner_text().startswith(f"{t:.1f}")
        # play moves time on
        page.locator("#slider").fill("10")
        page.select_option("#speed", "30")
        page.click("#btn-play")
        page.wait_for_function("() => Number(document.getElementById('slider').value) > 20", timeout=10_000)
        page.click("#btn-play")
        page.screenshot(path=str(tmp_path / "playback.png"))
    finally:
        srv.stop()
    # the command itself: serves, then exits
    r = subprocess.run([sys.executable, "-m", "tools.cli", "view", str(out), "--for", "0.5"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "http://127.0.0.1:" in r.stderr
    r = subprocess.run([sys.executable, "-m", "tools.cli", "view", str(tmp_path)], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "no world.mcap" in r.stderr


def test_playback_gamma_basemap_and_scenario_toml(live_run, page, tmp_path):
    """``hil view`` with ``--basemap``: the tiles drawn under the map, fetched from the page's own server; the γ map
    at the slider's time has the cells flight.mcap's measurements reached by then; the run wrote scenario.toml."""
    from tests.tools.test_view_basemap import make_mbtiles
    from tools import scenario as scenario_mod
    from tools.view_basemap import add_to_scene
    from tools.view_playback import recording
    from tools.view_server import ViewServer

    proc, _, _, out = live_run
    if proc.poll() is None:
        proc.wait(timeout=120)
    assert scenario_mod.load(out / "scenario.toml").to_dict()["ues"] == scenario_mod.load("ci_smoke").to_dict()["ues"]
    rec = recording(out)
    o = rec["origin"]
    bm = add_to_scene(rec["scene"], make_mbtiles(tmp_path / "site.mbtiles", o[0], o[1]), o)
    srv = ViewServer(rec["scene"], recording=rec, basemap=bm).start()
    try:
        page.goto(srv.url)
        page.wait_for_function("() => document.getElementById('conn').textContent === 'playback'")
        n_tiles = len(rec["scene"]["basemap"]["tiles"])
        assert n_tiles > 0 and page.locator("#l-basemap image").count() == n_tiles
        status = page.evaluate("() => fetch(document.querySelector('#l-basemap image').getAttribute('href'))"
                               ".then(r => [r.status, r.headers.get('content-type')])")
        assert status == [200, "image/png"]
        h = rec["gamma"]["ues"]["UE1"]
        page.select_option("#gamma-ue", "UE1")
        for t in (h["t"][len(h["t"]) // 3], rec["t_end"]):
            page.locator("#slider").fill(f"{t:.1f}")
            want = len({k for tk, k in zip(h["t"], h["k"], strict=True) if tk <= round(t, 1) + 1e-9})
            got = page.locator("#l-gamma rect.gamma-cell").count()
            assert got == want > 0, (t, got, want)
        page.screenshot(path=str(tmp_path / "basemap-gamma.png"))
    finally:
        srv.stop()


def test_field_log_playback(live_run, page, tmp_path):
    """A flight.mcap alone (a field log: no world.mcap): played from the mission's area, no truth layer, the UAV
    at the slider's time where the log's /uav/fix put it."""
    import shutil

    from onboard.log import iter_topic
    from onboard.mission_config import load_mission
    from tools.view_playback import recording
    from tools.view_server import ViewServer

    proc, _, _, out = live_run
    if proc.poll() is None:
        proc.wait(timeout=120)
    field = tmp_path / "field"
    field.mkdir()
    for name in ("flight.mcap", "mission.toml"):
        shutil.copy(out / name, field / name)
    area = load_mission(field / "mission.toml").area
    fixes = [(ns * 1e-9, v) for ns, v in iter_topic(field / "flight.mcap", "/uav/fix")]
    rec = recording(field)
    assert rec["field"] and rec["truth"] == [] and rec["scene"]["gnb"] is None
    srv = ViewServer(rec["scene"], recording=rec).start()
    try:
        page.goto(srv.url)
        page.wait_for_function("() => document.getElementById('conn').textContent === 'playback'")
        assert not page.locator("#layer-truth-row").is_visible() and page.locator("#l-truth .truth-ue").count() == 0
        t0, fix = fixes[len(fixes) // 2]
        page.locator("#slider").fill(f"{t0 + 0.05:.1f}")
        want = [v for t, v in fixes if t <= round(t0 + 0.05, 1) + 1e-9][-1]
        e, n = area.to_enu(want["latitude"], want["longitude"])
        ue, un, _ = _uav(page)
        assert (ue, un) == (pytest.approx(float(e), abs=0.01), pytest.approx(float(n), abs=0.01))
        assert page.locator("#l-ues .ue-est").count() >= 1
        page.screenshot(path=str(tmp_path / "field.png"))
    finally:
        srv.stop()
    r = subprocess.run([sys.executable, "-m", "tools.cli", "view", str(field / "flight.mcap"), "--for", "0.5"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "http://127.0.0.1:" in r.stderr, r.stderr


def test_debrief_file(live_run, page, tmp_path):
    """``hil debrief``: one HTML file that needs nothing else (opened from disk), and its PNG."""
    from tools.view_playback import main_debrief

    proc, _, _, out = live_run
    if proc.poll() is None:
        proc.wait(timeout=120)
    html = tmp_path / "debrief.html"
    assert main_debrief([str(out), "--out", str(html)]) == 0
    text = html.read_text()
    assert "src=\"http" not in text and "href=\"http" not in text and "view.js" not in text.split("<script>")[0]
    png = html.with_suffix(".png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    page.goto(html.as_uri())
    page.wait_for_function("() => document.getElementById('conn').textContent === 'debrief'")
    assert page.locator("#timeline-list li").count() > 5
    assert page.locator("#l-ues .ue-est").count() == 2  # both UEs' final estimates


def test_connection_lost(page):
    """A page whose server goes away says so."""
    from tools import scenario
    from tools.view_server import ViewServer
    from tools.view_state import ViewState, scene

    state = ViewState(scene(scenario.load("ci_smoke")))
    srv = ViewServer(state.scene, state=state).start()
    stop = threading.Event()

    def feed():
        t = 0.0
        while not stop.wait(0.1):
            t += 0.1
            state.update(uav={"t": t, "east": t, "north": 0.0, "up": 10.0, "yaw_deg": 90.0, "speed": 1.0,
                              "on_ground": False}, status={"sim_t": t})

    th = threading.Thread(target=feed, daemon=True)
    th.start()
    try:
        page.goto(srv.url)
        page.wait_for_function("() => document.getElementById('conn').textContent === 'live'")
        page.wait_for_function("() => viewStats.updates > 3")
    finally:
        stop.set()
        srv.stop()
    page.wait_for_function("() => /connection lost/.test(document.getElementById('conn').textContent)",
                           timeout=10_000)
    assert page.locator("#conn.lost").is_visible()
