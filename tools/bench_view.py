"""`hil bench view`: the live page's responsiveness through a whole run, in a real browser (issue #14).

Flies ``helifly_6ue`` (``--quick``: ``ci_smoke``) as ``hil run --clock realtime --speedup 10 --view-port 0 --gcs
none`` (its own process, as an operator runs it) and watches its page in headless Chromium (Python playwright
driving the system's ``chromium``, as tests/tools/test_view_browser.py does) until the run ends. Figures:

- ``latency_ms``: per state the page received, server state time (``wall_ms``, stamped when the state changed) →
  the frame that shows it drawn (p50, p99, max; also for the run's ``second_half``, to show it does not grow),
  and its parts ``server_ms`` (waiting in the server) and ``transit_ms`` (socket and the browser's event loop);
- ``updates_per_s``: states received per wall second, ``frames``: frames drawn (several states coalesce into one);
- ``heap_mb``: the page's JS heap (CDP ``Performance.getMetrics`` JSHeapUsedSize) first, largest and last, sampled
  every 2 s, and ``dom_nodes`` largest and last: bounded means the last is not the first times the run's length;
- ``sim_s``, ``wall_s``, ``realtime_factor`` of the run.

The goal (issue #14): latency p99 ≤ 200 ms, heap bounded. Needs playwright and a Chromium; reports
``{"error": ...}`` without them.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _pct(v: list[float], q: float) -> float | None:
    v = sorted(v)
    return round(v[min(len(v) - 1, int(q * len(v)))], 1) if v else None


def _fig(v: list[float]) -> dict:
    return {"n": len(v), "p50": _pct(v, 0.5), "p99": _pct(v, 0.99), "max": round(max(v), 1) if v else None}


def run(quick: bool = False, scenario: str | None = None, speedup: float = 10.0) -> dict:
    from tools.view_playback import find_browser

    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        return {"error": "playwright is not installed (pip install playwright)"}
    browser_bin = find_browser()
    if browser_bin is None:
        return {"error": "no Chromium found (apt install chromium, or $LAWN_HIL_CHROMIUM)"}
    scenario = scenario or ("ci_smoke" if quick else "helifly_6ue")
    with tempfile.TemporaryDirectory(prefix="hil-bench-view-") as tmp:
        cmd = [sys.executable, "-m", "tools.cli", "run", scenario, "--clock", "realtime", "--speedup", str(speedup),
               "--gcs", "none", "--view-port", "0", "--out", str(Path(tmp) / "run"), "--quiet", "--json"]
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=dict(os.environ, JSBSIM_DEBUG="0"))
        url, lines = None, []
        end = time.monotonic() + 120
        while url is None and time.monotonic() < end:
            line = proc.stderr.readline()
            if not line:
                break
            lines.append(line)
            m = re.search(r"live view (http://\S+)", line)
            url = m.group(1) if m else None
        if url is None:
            proc.kill()
            proc.wait()
            return {"error": "no live view address: " + " | ".join(x.strip() for x in lines[-5:])}
        threading.Thread(target=proc.stderr.read, daemon=True).start()
        reader = threading.Thread(target=proc.stdout.read, daemon=True)
        reader.start()
        heap, nodes = [], []
        t0 = time.monotonic()
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=browser_bin, args=["--no-sandbox"])
            page = b.new_page(viewport={"width": 1400, "height": 900})
            cdp = page.context.new_cdp_session(page)
            cdp.send("Performance.enable")
            page.goto(url)
            while proc.poll() is None:
                metrics = {m["name"]: m["value"] for m in cdp.send("Performance.getMetrics")["metrics"]}
                heap.append(metrics.get("JSHeapUsedSize", 0) / 1e6)
                nodes.append(int(metrics.get("Nodes", 0)))
                time.sleep(2.0)
            wall = time.monotonic() - t0
            try:
                page.wait_for_function("() => /run ended/.test(document.getElementById('conn').textContent)",
                                       timeout=10_000)
            except Exception:  # noqa: BLE001 - the figures are still worth printing
                pass
            stats = page.evaluate("() => ({all: viewStats.latencies, server: viewStats.server, "
                                  "transit: viewStats.transit, updates: viewStats.updates, frames: viewStats.frames})")
            b.close()
        proc.wait()
        reader.join(timeout=10)
        import json

        try:
            summary = json.loads((Path(tmp) / "run" / "summary.json").read_text())
        except (OSError, ValueError):
            summary = {}
    n = len(stats["all"])
    second = stats["all"][n // 2:]
    return {
        "scenario": scenario, "speedup": speedup,
        "latency_ms": {**_fig(stats["all"]), "second_half": _fig(second)},
        "server_ms": _fig(stats["server"]), "transit_ms": _fig(stats["transit"]),
        "updates_per_s": round(stats["updates"] / wall, 2) if wall > 0 else None, "frames": stats["frames"],
        "heap_mb": {"first": round(heap[0], 2) if heap else None, "max": round(max(heap), 2) if heap else None,
                    "last": round(heap[-1], 2) if heap else None, "samples": len(heap)},
        "dom_nodes": {"max": max(nodes) if nodes else None, "last": nodes[-1] if nodes else None},
        "sim_s": summary.get("sim_time_s"), "wall_s": round(wall, 1),
        "realtime_factor": summary.get("realtime_factor"), "phase": summary.get("phase"),
        "note": summary.get("note"),
        "goal_p99_ms": 200, "meets_p99": (_fig(stats["all"])["p99"] or 1e9) <= 200,
    }
