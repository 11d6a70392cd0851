"""The run's event stream (design.md, "Rehearsal"): faults, operator actions, phases, failsafes, on one bus.

Every source (the scenario's ``[faults]`` timeline, ``hil inject`` through the control socket, a ground station's
PARAM_SET of a ``SIM_*`` parameter, the onboard stack's own timeline) publishes :class:`Event` s on the run's
:class:`EventBus`; every sink reads the same stream: the world log (``/events``, and a ``foxglove.Log`` line on
``/log`` so Foxglove's Log panel shows it, :func:`log_to_world`), summary.json's ``timeline``
(:class:`TimelineCollector`), and later the live page and a Foxglove server (:meth:`EventBus.subscribe`).

Threads: the real-time clock publishes from its own thread, the control socket from another. ``publish`` takes a
short lock (index, history, inline subscribers) and never waits on a subscriber: a normal subscriber gets its events
through a bounded queue drained by a thread of its own (a slow or stuck one loses the oldest events, counted in
:attr:`Subscription.dropped`, and never stalls the simulation); ``inline=True`` subscribers are called in the
publisher's thread, in order — for the cheap, deterministic sinks (the world log, the timeline), whose output must
not depend on thread scheduling.

Time is sim time (s) only: lockstep runs give the same events at the same times.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

#: The kinds of event (``Event.kind``).
KINDS = ("fault_start", "fault_end", "operator", "phase", "failsafe", "mode", "param", "statustext", "log")
#: Who publishes (``Event.source``): the scenario's [faults], the control socket, a ground station, the onboard
#: stack, the vehicle (autopilot), the harness itself.
SOURCES = ("scenario", "inject", "gcs", "onboard", "vehicle", "harness")

HISTORY = 10_000  # events kept for late subscribers (EventBus.since)
QUEUE = 1_000  # events queued per asynchronous subscriber before the oldest are dropped

#: foxglove.Log level of each kind (2 info, 3 warning, 4 error) on the world log's /log topic.
LOG_LEVEL = {"fault_start": 3, "fault_end": 2, "failsafe": 3, "log": 2}


@dataclass(frozen=True)
class Event:
    """One thing that happened in the run.

    Parameters
    ----------
    t_sim : s of sim time at which it happened (for a fault: when it took effect).
    kind : one of :data:`KINDS`.
    name : what happened, short (a fault's catalogue name, a phase, a mode, a parameter name).
    source : one of :data:`SOURCES` (free text is accepted for a source not listed).
    detail : JSON-able parameters (a fault's parameters and duration, a parameter's value, ...).
    index : position on the bus (assigned by :meth:`EventBus.publish`; −1 before).
    """

    t_sim: float
    kind: str
    name: str
    source: str
    detail: Mapping[str, Any] = field(default_factory=dict)
    index: int = -1

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"Event.kind {self.kind!r} is not one of {', '.join(KINDS)}")

    def to_dict(self) -> dict[str, Any]:
        """summary.json's timeline entry: {t, kind, name, source, detail}."""
        return {"t": float(self.t_sim), "kind": self.kind, "name": self.name, "source": self.source,
                "detail": dict(self.detail)}

    def text(self) -> str:
        """One human line (the world log's /log, ``hil inject`` replies)."""
        extra = ", ".join(f"{k}={v}" for k, v in self.detail.items() if k not in ("params",))
        params = self.detail.get("params") or {}
        if params:
            extra = ", ".join([*(f"{k}={v}" for k, v in params.items()), *([extra] if extra else [])])
        return f"{self.kind} {self.name} ({self.source})" + (f": {extra}" if extra else "")


class Subscription:
    """A subscriber's handle: ``unsubscribe()`` (also by calling it), ``dropped`` events (queue overflow)."""

    def __init__(self, bus: EventBus, callback: Callable[[Event], None], inline: bool, maxlen: int):
        self.bus = bus
        self.callback = callback
        self.inline = inline
        self.dropped = 0
        self.errors = 0
        self.active = True
        self._queue: deque[Event] = deque()
        self._maxlen = maxlen
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None
        if not inline:
            self._thread = threading.Thread(target=self._run, name="event-subscriber", daemon=True)
            self._thread.start()

    def _offer(self, ev: Event) -> None:
        if self.inline:
            self._call(ev)
            return
        with self._cond:
            if len(self._queue) >= self._maxlen:
                self._queue.popleft()
                self.dropped += 1
            self._queue.append(ev)
            self._cond.notify()

    def _call(self, ev: Event) -> None:
        try:
            self.callback(ev)
        except Exception:  # noqa: BLE001 - a failing subscriber never breaks the publisher or the others
            self.errors += 1

    def _run(self) -> None:
        while True:
            with self._cond:
                while self.active and not self._queue:
                    self._cond.wait()
                if not self._queue:
                    return
                ev = self._queue.popleft()
            self._call(ev)

    def flush(self, timeout: float = 2.0) -> bool:
        """Wait until the queue is empty (asynchronous subscribers; tests and the end of a run)."""
        import time

        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self._cond:
                if not self._queue:
                    return True
            time.sleep(0.005)
        return False

    def unsubscribe(self) -> None:
        self.bus._remove(self)
        with self._cond:
            self.active = False
            self._queue.clear()
            self._cond.notify_all()

    __call__ = unsubscribe


class EventBus:
    """The run's event stream: publish, subscribe, a bounded history for late subscribers.

    Parameters
    ----------
    history : events kept (``since``); older ones are forgotten (their indices stay unique).
    """

    def __init__(self, history: int = HISTORY):
        self._lock = threading.RLock()  # re-entrant: an inline subscriber may publish
        self._history: deque[Event] = deque(maxlen=history)
        self._subs: list[Subscription] = []
        self._next = 0

    def publish(self, ev: Event) -> Event:
        """Number ``ev``, keep it, hand it to every subscriber; returns the numbered event. Never blocks on a
        subscriber (inline ones run here and must be quick)."""
        with self._lock:
            ev = Event(float(ev.t_sim), ev.kind, str(ev.name), str(ev.source), dict(ev.detail), self._next)
            self._next += 1
            self._history.append(ev)
            subs = list(self._subs)
            for s in subs:
                s._offer(ev)
        return ev

    def emit(self, t_sim: float, kind: str, name: str, source: str, **detail: Any) -> Event:
        """``publish(Event(t_sim, kind, name, source, detail))``."""
        return self.publish(Event(t_sim, kind, name, source, detail))

    def subscribe(self, callback: Callable[[Event], None], *, inline: bool = False, replay: bool = False,
                  maxlen: int = QUEUE) -> Subscription:
        """Call ``callback(event)`` for every event published from now on (with ``replay``, the history first).

        The returned :class:`Subscription` unsubscribes when called. ``inline`` subscribers run in the publisher's
        thread (keep them quick); the others in a thread of their own behind a queue of ``maxlen`` events.
        """
        with self._lock:
            sub = Subscription(self, callback, inline, maxlen)
            if replay:
                for ev in self._history:
                    sub._offer(ev)
            self._subs.append(sub)
        return sub

    def _remove(self, sub: Subscription) -> None:
        with self._lock:
            if sub in self._subs:
                self._subs.remove(sub)

    def since(self, index: int = 0) -> list[Event]:
        """The events kept whose index is ≥ ``index`` (a late subscriber catches up, then subscribes)."""
        with self._lock:
            return [ev for ev in self._history if ev.index >= index]

    @property
    def count(self) -> int:
        """Events published so far."""
        with self._lock:
            return self._next

    def close(self) -> None:
        """Stop every subscriber's thread (events already queued are dropped)."""
        with self._lock:
            subs = list(self._subs)
        for s in subs:
            s.unsubscribe()


class TimelineCollector:
    """An inline subscriber that keeps every event for summary.json's ``timeline``."""

    def __init__(self, bus: EventBus):
        self.events: list[Event] = []
        self.sub = bus.subscribe(self.events.append, inline=True, replay=True)

    def timeline(self, onboard: Iterable[Mapping[str, Any]] | None = None) -> list[dict[str, Any]]:
        """The run's timeline, in time order: the bus's events, merged with the onboard stack's own timeline
        (``FlightResult.to_dict()["timeline"]``: dicts with ``t`` and ``kind`` at least), given source
        ``"onboard"``. Ties keep bus events first, then onboard's in their order."""
        rows = [(ev.t_sim, 0, i, ev.to_dict()) for i, ev in enumerate(self.events)]
        for i, entry in enumerate(onboard or ()):
            row = onboard_entry(entry)
            if row is not None:
                rows.append((row["t"], 1, i, row))
        rows.sort(key=lambda r: (r[0], r[1], r[2]))
        return [r[3] for r in rows]


def onboard_entry(entry: Mapping[str, Any]) -> dict[str, Any] | None:
    """One entry of onboard's own record as a summary timeline row ({t, kind, name, source "onboard", detail}), or
    None when it has no time.

    ``FlightResult.to_dict()`` has ``timeline`` entries ``{t, event, phase, detail}`` (event ``phase`` → kind
    "phase" named after the phase; ``pause``, ``resume``, ``search_ended`` → kind "operator" named after the event)
    and ``operator_actions`` ``{t, action, mode, by, detail}`` (kind "operator" named after the action). Entries
    with their own ``kind`` keep it (an unknown kind becomes "log"); other keys go into ``detail``."""
    if not isinstance(entry, Mapping):
        return None
    t = entry.get("t", entry.get("t_sim"))
    if not isinstance(t, int | float) or isinstance(t, bool) or t != t:
        return None
    used = {"t", "t_sim", "kind", "name", "detail", "source"}
    if "kind" in entry:
        kind = str(entry["kind"])
        name = entry.get("name", entry.get("action", entry.get("event", kind)))
    elif "event" in entry and entry["event"] == "phase":
        kind, name = "phase", entry.get("phase", "phase")
        used |= {"event", "phase"}
    elif "event" in entry:
        kind, name = "operator", entry["event"]
        used.add("event")
    elif "action" in entry:
        kind, name = "operator", entry["action"]
        used.add("action")
    else:
        kind, name = "log", entry.get("name", "onboard")
    raw = entry.get("detail")
    detail: dict[str, Any] = (dict(raw) if isinstance(raw, Mapping) else
                              {"detail": raw} if raw not in (None, "") else {})  # fmt: skip
    detail.update({k: v for k, v in entry.items() if k not in used})
    if kind not in KINDS:
        detail.setdefault("onboard_kind", kind)
        kind = "log"
    return {"t": float(t), "kind": kind, "name": str(name), "source": "onboard", "detail": detail}


def onboard_record(result: Mapping[str, Any] | None) -> list[Mapping[str, Any]]:
    """Onboard's own timeline and operator actions from a ``FlightResult.to_dict()`` (what
    :meth:`TimelineCollector.timeline` merges), in their order."""
    if not result:
        return []
    return [*(result.get("timeline") or []), *(result.get("operator_actions") or [])]


def log_to_world(bus: EventBus, worldlog) -> Subscription:
    """Write every event to ``worldlog`` (``tools.worldlog.WorldLog``): ``/events`` (``lawnhil.Event``) and a
    ``foxglove.Log`` line on ``/log``; inline, so the log's order is the bus's order."""

    def write(ev: Event) -> None:
        worldlog.event(ev)

    return bus.subscribe(write, inline=True, replay=True)
