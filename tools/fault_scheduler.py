"""Applying faults: the scheduler the clock asks before it steps past a fault's start or end, and the world's sinks.

:class:`FaultScheduler` holds the run's fault events (the scenario's timeline, and live ones from the control
socket) and applies each at its exact sim time: the clock (``tools.world.LockstepTimeline.advance_to``, in lockstep
and in the real-time clock's thread alike) calls :meth:`FaultScheduler.due` before every step and stops a step at
:meth:`FaultScheduler.next_time`, so the vehicle stands at the fault's time when it is applied. Each start and end
is published on the event stream (``fault_start`` / ``fault_end``, tools.events) at that time.

:class:`WorldSinks` turns a fault into actions on the world (docs/faults.md, "fault → SIM_* parameter(s)"):

- ``sitl``: ``vehicle.set_param(name, value)`` (the vehicle's ArduPilot ``SIM_*`` parameters; before it exists,
  ``vehicle.params.set``), the values before the fault read back (``vehicle.get_param`` / ``vehicle.params``,
  else ArduPilot's defaults, :data:`SIM_DEFAULTS`) and restored at its end;
- ``router``: ``vehicle.endpoint.set_link_down(role, down)`` (role "onboard" or "gcs"); the scenario's
  ``mavlink_outages`` are ``onboard_link_down`` events like any other;
- ``rf``: ``scene.set_ue_active(ue, active, t)``, ``pluto.overflow(n)``, ``pluto.set_usb_connected(up, t)``.

A fault the world cannot apply (a vehicle without that ``SIM_*`` parameter, no router) is refused when injected
live (:meth:`FaultScheduler.inject` raises :class:`tools.faults.FaultError`); from the scenario it is published with
``applied: false`` and the reason, and the run goes on.

Ground stations: :func:`watch_sim_params` publishes a ``param`` event (source "gcs") for every ``SIM_*`` parameter
set on the vehicle by anything but a fault, with the catalogue fault it belongs to.
"""

from __future__ import annotations

import heapq
import math
import threading
from collections.abc import Callable, Mapping
from typing import Any

from tools.events import EventBus
from tools.faults import CATALOGUE, FaultError, FaultRequest, conflicts, fault_of_param, request

#: ArduPilot SITL's defaults of the SIM_* parameters the catalogue sets (restored when the value before a fault
#: cannot be read back from the vehicle).
SIM_DEFAULTS = {"SIM_GPS1_ENABLE": 1.0, "SIM_GPS1_GLTCH_X": 0.0, "SIM_GPS1_GLTCH_Y": 0.0,
                "SIM_BATT_VOLTAGE": 12.6, "SIM_BATT_CAP_AH": 0.0, "SIM_ENGINE_FAIL": 0.0, "SIM_ENGINE_MUL": 1.0,
                "SIM_WIND_SPD": 0.0, "SIM_WIND_DIR": 180.0, "SIM_WIND_TURB": 0.0, "SIM_RC_FAIL": 0.0}


class FaultUnsupported(FaultError):
    """The world has no way to apply this fault (names what is missing)."""


class WorldSinks:
    """Where faults land in a ``tools.world.World`` (or any object with ``vehicle``, ``scene``, ``pluto`` and
    ``scenario`` attributes; missing ones make the faults that need them unsupported)."""

    def __init__(self, world: Any):
        self.world = world
        self.applying = False  # set while a fault writes SIM_* parameters (watch_sim_params ignores those)

    # -- support checks ---------------------------------------------------------------------------------------
    def check(self, req: FaultRequest) -> None:
        """Raise :class:`FaultUnsupported` when ``req`` cannot be applied to this world."""
        spec = req.spec
        if spec.sink == "sitl":
            for name in spec.sim_params(req.params, self._ctx()):
                self._param_setter(name)
        elif spec.sink == "router":
            if self._link_switch() is None:
                raise FaultUnsupported("fault", f"{req.fault} needs the MAVLink router "
                                                "(vehicle.endpoint.set_link_down), which this vehicle lacks")
        elif req.fault == "ue_silent":
            scene = getattr(self.world, "scene", None)
            if scene is None or not hasattr(scene, "set_ue_active"):
                raise FaultUnsupported("fault", "ue_silent needs an RF scene with set_ue_active")
            try:
                scene.ue_active(req.params["ue"], 0.0)
            except KeyError as exc:
                raise FaultUnsupported("ue", str(exc.args[0])) from None
        else:
            pluto = getattr(self.world, "pluto", None)
            need = "overflow" if req.fault == "sdr_overflow" else "set_usb_connected"
            if pluto is None or not hasattr(pluto, need):
                raise FaultUnsupported("fault", f"{req.fault} needs the virtual Pluto's {need}")

    def _ctx(self) -> dict[str, Any]:
        sc = getattr(self.world, "scenario", None)
        return {"lat_deg": sc.origin.lat_deg if sc is not None else 0.0}

    def _param_setter(self, name: str) -> Callable[[str, float], None]:
        vehicle = getattr(self.world, "vehicle", None)
        fn = getattr(vehicle, "set_param", None)
        if fn is not None:
            return fn
        params = getattr(vehicle, "params", None)
        if params is not None and name in getattr(params, "values", {}):
            return params.set
        raise FaultUnsupported("fault", f"the vehicle has no parameter {name} (no set_param and not among its "
                                        "parameters): the SIM_* fault effects are not in this sitl")

    def _get_param(self, name: str) -> float:
        vehicle = getattr(self.world, "vehicle", None)
        for getter in (getattr(vehicle, "get_param", None),
                       getattr(getattr(vehicle, "params", None), "__getitem__", None)):
            if getter is None:
                continue
            try:
                v = getter(name)
            except (KeyError, ValueError, TypeError):
                continue
            if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
                return float(v)
        return SIM_DEFAULTS.get(name, 0.0)

    def _set_param(self, name: str, value: float) -> None:
        fn = self._param_setter(name)
        self.applying = True
        try:
            res = fn(name, float(value))
        finally:
            self.applying = False
        if isinstance(res, tuple) and res and res[0] is False:
            raise FaultUnsupported("fault", f"the vehicle refused {name} = {value:g}: {res[1] if len(res) > 1 else ''}")
        if res is False:
            raise FaultUnsupported("fault", f"the vehicle refused {name} = {value:g}")

    def _link_switch(self) -> Callable[[str, bool], Any] | None:
        return getattr(getattr(getattr(self.world, "vehicle", None), "endpoint", None), "set_link_down", None)

    # -- applying -----------------------------------------------------------------------------------------------
    def start(self, req: FaultRequest) -> dict[str, Any]:
        """Apply ``req`` at its start; returns what was done (for the event's detail and :meth:`end`)."""
        spec = req.spec
        if spec.sink == "sitl":
            values = spec.sim_params(req.params, self._ctx())
            before = {n: self._get_param(n) for n in values}
            for n, v in values.items():
                self._set_param(n, v)
            return {"sim_params": values, "restore": before}
        if spec.sink == "router":
            role = "onboard" if req.fault == "onboard_link_down" else "gcs"
            switch = self._link_switch()
            if switch is not None:
                switch(role, True)
                return {"link": role, "via": "router"}
            self.check(req)
        if req.fault == "ue_silent":
            self.world.scene.set_ue_active(req.params["ue"], False, req.start_s)
            return {"ue": req.params["ue"]}
        if req.fault == "sdr_overflow":
            self.world.pluto.overflow(req.params["buffers"])
            return {"buffers": req.params["buffers"]}
        self.world.pluto.set_usb_connected(False, req.start_s)
        return {}

    def end(self, req: FaultRequest, state: Mapping[str, Any]) -> dict[str, Any]:
        """Undo ``req`` at its end (``state`` is what :meth:`start` returned)."""
        spec = req.spec
        if spec.sink == "sitl":
            for n, v in (state.get("restore") or {}).items():
                self._set_param(n, v)
            return {"sim_params": dict(state.get("restore") or {})}
        if spec.sink == "router":
            switch = self._link_switch()
            if switch is not None:
                switch(state.get("link", "onboard"), False)
            return {"link": state.get("link")}
        if req.fault == "ue_silent":
            self.world.scene.set_ue_active(req.params["ue"], True, req.end_s)
            return {"ue": req.params["ue"]}
        if req.fault == "usb_disconnect":
            self.world.pluto.set_usb_connected(True, req.end_s)
        return {}


class FaultScheduler:
    """The run's fault events, applied at their sim times (see the module docstring).

    Parameters
    ----------
    bus : the run's event stream (fault_start / fault_end are published there)
    sinks : :class:`WorldSinks` (or an object with ``check``, ``start``, ``end``)
    now : the current sim time (s) of the world (live injections start then)
    ue_ids : the scenario's UE ids (a live ue_silent must name one)
    """

    def __init__(self, bus: EventBus, sinks: Any, now: Callable[[], float], ue_ids: tuple[str, ...] | None = None):
        self.bus, self.sinks, self.now, self.ue_ids = bus, sinks, now, ue_ids
        self._lock = threading.Lock()
        self._heap: list[tuple[float, int, int, str, FaultRequest]] = []  # (time, order, seq, "start"/"end", req)
        self._seq = 0
        self._requests: list[FaultRequest] = []
        self._state: dict[int, dict[str, Any]] = {}  # seq → what start() did
        self._active: dict[int, FaultRequest] = {}
        self.applied = 0

    def schedule(self, req: FaultRequest) -> None:
        """Add a validated event (its start and, with a duration, its end) to the timeline."""
        with self._lock:
            self._add(req)

    def _add(self, req: FaultRequest) -> None:
        seq = self._seq
        self._seq += 1
        self._requests.append(req)
        heapq.heappush(self._heap, (req.start_s, 1, seq, "start", req))
        if not req.spec.instant and req.duration_s is not None:
            heapq.heappush(self._heap, (req.end_s, 0, seq, "end", req))  # at one instant, ends go before starts

    def inject(self, fault: str, params: Mapping[str, Any] | None = None, duration_s: Any = None,
               source: str = "inject") -> FaultRequest:
        """A live fault, starting at the current sim time; :class:`FaultError` when unknown, badly parametrised,
        unsupported by this world, or in conflict with one active or scheduled. Thread-safe (the control socket);
        the clock applies it before its next step."""
        t = float(self.now())
        req = request(fault, params or {}, start_s=max(t, 0.0), duration_s=duration_s, source=source,
                      ue_ids=self.ue_ids)
        self.sinks.check(req)
        with self._lock:
            for other in self._requests:
                if other.end_s > t and conflicts(other, req):
                    end = "the end of the run" if other.duration_s is None else f"{other.end_s:.1f} s"
                    raise FaultError("fault", f"{fault} conflicts with {other.fault} ({other.source}, "
                                              f"{other.start_s:.1f} s – {end}) on the same target")
            self._add(req)
        return req

    def next_time(self) -> float:
        """The sim time (s) of the next start or end to apply (inf when none)."""
        with self._lock:
            return self._heap[0][0] if self._heap else math.inf

    def due(self, t: float) -> int:
        """Apply every start and end at or before sim time ``t`` (s), in time order; returns how many."""
        n = 0
        while True:
            with self._lock:
                if not self._heap or self._heap[0][0] > t + 1e-9:
                    return n
                when, _, seq, what, req = heapq.heappop(self._heap)
            n += 1
            if what == "start":
                self._start(seq, req, when)
            else:
                self._end(seq, req, when)

    def _start(self, seq: int, req: FaultRequest, when: float) -> None:
        detail: dict[str, Any] = {"params": dict(req.params), "duration_s": req.duration_s,
                                  "end_s": None if req.duration_s is None else req.end_s, "sink": req.spec.sink}
        if req.note:
            detail["from"] = req.note
        try:
            self.sinks.check(req)
            state = self.sinks.start(req)
            detail.update({k: v for k, v in state.items() if k != "restore"})
            detail["applied"] = True
            self._state[seq] = state
            self._active[seq] = req
            self.applied += 1
        except (FaultError, KeyError, ValueError, TypeError, OSError) as exc:
            detail.update(applied=False, error=str(exc))
            self._drop_end(seq)
        self.bus.emit(when, "fault_start", req.fault, req.source, **detail)

    def _drop_end(self, seq: int) -> None:
        with self._lock:
            self._heap = [e for e in self._heap if e[2] != seq]
            heapq.heapify(self._heap)

    def _end(self, seq: int, req: FaultRequest, when: float) -> None:
        state = self._state.pop(seq, None)
        self._active.pop(seq, None)
        if state is None:
            return
        detail: dict[str, Any] = {"params": dict(req.params), "started_s": req.start_s}
        try:
            detail.update(self.sinks.end(req, state))
        except (FaultError, KeyError, ValueError, TypeError, OSError) as exc:
            detail["error"] = str(exc)
        self.bus.emit(when, "fault_end", req.fault, req.source, **detail)

    def status(self) -> dict[str, Any]:
        """Active and scheduled faults (the control socket's ``status``)."""
        with self._lock:
            pending = sorted({seq: req for _, _, seq, what, req in self._heap if what == "start"}.items())
            active = sorted(self._active.items())
        return {"t_sim": float(self.now()), "active": [r.to_dict() for _, r in active],
                "scheduled": [r.to_dict() for _, r in pending]}


def watch_sim_params(bus: EventBus, vehicle: Any, sinks: WorldSinks | None = None) -> bool:
    """Publish a ``param`` event (source "gcs") for each ``SIM_*`` parameter set on ``vehicle`` (its
    ``params.listeners``, ``sitl.autopilot.Params``) other than by a fault (``sinks.applying``), at the vehicle's sim
    time, naming the catalogue fault it belongs to. Returns whether the vehicle can be watched."""
    params = getattr(vehicle, "params", None)
    listeners = getattr(params, "listeners", None)
    if listeners is None:
        return False

    def on_param(name: str, value: float) -> None:
        if not str(name).startswith("SIM_") or (sinks is not None and sinks.applying):
            return
        t = float(getattr(vehicle, "time", 0.0))
        detail = {"value": float(value)}
        fault = fault_of_param(name)
        if fault is not None:
            detail["fault"] = fault
        bus.emit(t, "param", str(name), "gcs", **detail)

    listeners.append(on_param)
    return True


__all__ = ["CATALOGUE", "FaultScheduler", "FaultUnsupported", "SIM_DEFAULTS", "WorldSinks", "watch_sim_params"]
