"""``hil run --view``: the live page of a running world, fed off the simulation's threads.

Three feeds, none of them in the clock's path: the run's event stream (``EventBus.subscribe``, asynchronous: a
queue drained by the subscriber's own thread), a 10 Hz poller that copies the newest truth sample, sim time and the
onboard stack's newest ground-station telemetry (estimates, phase: what ``hil run``'s progress line reads), and a
MAVLink ground station (``tools.view_gcs``) on a link of the vehicle's own (mode, arming, battery, GNSS, the guided
target, STATUSTEXT; the RTL/LAND/pause/resume buttons). Fault buttons go through the run's control socket, as
``hil inject`` does.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path

from tools.view_state import ViewState, enu_mapper, scene, ue_entries

POLL_HZ = 10.0
#: The ground-station link ``hil run --view`` adds for the page (a free port on loopback).
VIEW_GCS_URL = "tcpin:127.0.0.1:0"


class LiveView:
    """The page of a live run: :class:`~tools.view_state.ViewState` fed from ``world``, served on ``host:port``.

    Parameters
    ----------
    world : ``tools.world.World``
    run_dir : the run's directory (its control socket, for the fault buttons)
    telemetry : returns the newest onboard ground-station datagram (``onboard.gcs`` format) or None
    gcs_url : pymavlink URL of a ground-station link of the vehicle (None: no MAVLink state, no buttons)
    basemap : an MBTiles file drawn under the map (``tools.view_basemap``), or None
    """

    def __init__(self, world, run_dir: Path, telemetry: Callable[[], dict | None], *, host: str = "127.0.0.1",
                 port: int = 0, gcs_url: str | None = None, basemap: str | Path | None = None):
        from tools import control
        from tools.view_gcs import GcsClient
        from tools.view_server import ViewServer

        self.world = world
        self.scenario = world.scenario
        self.telemetry = telemetry
        self.state = ViewState(scene(self.scenario))
        self.basemap = None
        if basemap is not None:
            from tools.view_basemap import add_to_scene

            o = self.scenario.origin
            self.basemap = add_to_scene(self.state.scene, basemap, (o.lat_deg, o.lon_deg, o.alt_m))
        self.to_enu = enu_mapper(self.scenario)
        self.gcs = GcsClient(gcs_url, on_text=self._on_text) if gcs_url else None
        self.server = ViewServer(self.state.scene, state=self.state,
                                 command=self.gcs.command if self.gcs else None,
                                 fault=lambda req: control.request(run_dir, req, timeout=5.0), host=host, port=port,
                                 basemap=self.basemap)
        self._sub = world.events.subscribe(self._on_event, replay=True)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, name="view-poll", daemon=True)
        self._rtf: collections.deque[tuple[float, float]] = collections.deque(maxlen=40)
        self._last_tm = None
        self._phase = None
        self._mode = None
        self._v_max = 0.0

    @property
    def url(self) -> str:
        return self.server.url

    def start(self) -> LiveView:
        self.server.start()
        if self.gcs is not None:
            self.gcs.start()
        self._thread.start()
        return self

    # -- feeds ---------------------------------------------------------------------------------------------------
    def _on_event(self, ev) -> None:
        self.state.add_event(ev.to_dict())

    def _on_text(self, severity: int, text: str, compid: int) -> None:
        kind = "failsafe" if "failsafe" in text.lower() else "statustext"
        self.state.add_event({"t": self.world.timeline.t, "kind": kind, "name": text,
                              "source": "onboard" if compid == 191 else "vehicle", "detail": {"severity": severity}})

    def _poll(self) -> None:
        while not self._stop.wait(1.0 / POLL_HZ):
            try:
                self.tick()
            except Exception:  # noqa: BLE001 - the page must never stop the run
                pass

    def tick(self) -> None:
        """Copy the newest state in (the poller calls it at :data:`POLL_HZ`)."""
        tl = self.world.timeline
        t = float(tl.t)
        now = time.monotonic()
        self._rtf.append((now, t))
        w0, t0 = self._rtf[0]
        rtf = (t - t0) / (now - w0) if now - w0 > 0.5 else None
        hist = tl.history
        uav = None
        battery = None
        if hist:
            s = hist[-1]
            self._v_max = max(self._v_max, s.battery_voltage)
            uav = {"t": s.t, "east": s.enu[0], "north": s.enu[1], "up": s.enu[2],
                   "yaw_deg": math.degrees(s.yaw) % 360.0, "speed": math.hypot(s.vel_enu[0], s.vel_enu[1]),
                   "on_ground": s.on_ground}
            pct = s.battery_remaining * 100.0 if s.battery_remaining <= 1.0 else s.battery_remaining
            battery = {"voltage_v": s.battery_voltage, "remaining_pct": pct, "sag_v": self._v_max - s.battery_voltage}
        status = {"sim_t": t, "rtf": rtf, "battery": battery}
        ues = None
        tm = self.telemetry()
        if tm is not None and tm is not self._last_tm:
            self._last_tm = tm
            ues = ue_entries(tm.get("ues") or [], self.to_enu, tm.get("gamma_grid"))
            status["mission_t"] = tm.get("t")
            phase = tm.get("phase")
            if phase and phase != self._phase:
                self.state.add_event({"t": tm.get("t") or t, "kind": "phase", "name": str(phase), "source": "onboard",
                                      "detail": {}})
                self._phase = phase
            status["phase"] = phase or "-"
        target = None
        if self.gcs is not None:
            g = self.gcs.state()
            status["mavlink"] = {"connected": g["connected"], "mode": g.get("mode"), "armed": g.get("armed")}
            status["gnss"] = g.get("gnss")
            if g.get("mode") and g["mode"] != self._mode:
                self.state.add_event({"t": t, "kind": "mode", "name": g["mode"], "source": "vehicle", "detail": {}})
                self._mode = g["mode"]
            if g.get("target") and g["target"]["lat"]:
                target = self.to_enu(g["target"])
        truth = [{"id": u.id, "east": float(p[0]), "north": float(p[1])}
                 for u in self.scenario.ues for p in (u.position_at(t),)]
        self.state.update(uav=uav, status=status, ues=ues, truth=truth, target=target)

    def stop(self, ended: bool = True) -> None:
        """Stop feeding (the last state says the run ``ended``) and serving."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2)
        try:
            self.tick()
        except Exception:  # noqa: BLE001
            pass
        self.state.update(status={"ended": ended})
        self._sub.unsubscribe()
        if self.gcs is not None:
            self.gcs.stop()
        self.server.stop()
