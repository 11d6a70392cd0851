"""The scenario's ``[faults]`` table: the fault timeline (``[[faults.event]]``) and the two older keys.

::

    [faults]
    sdr_buffer_loss = 0.05                    # fraction of rx() captures lost at random (the "faults" stream)
    mavlink_outages = [[60.0, 5.0]]           # [start_s, duration_s]: onboard_link_down events

    [[faults.event]]
    fault = "gnss_loss"                       # a name of tools.faults.CATALOGUE (docs/faults.md)
    start_s = 120.0
    duration_s = 30.0                         # optional: without it, until the end of the run

    [[faults.event]]
    fault = "ue_silent"
    start_s = 40.0
    duration_s = 20.0
    ue = "UE2"                                # the fault's own parameters, beside the timing keys

Every error is a ``ScenarioError`` naming the file, the key (``faults.event[1].ue``) and why: an unknown fault
name, an unknown or bad parameter, a UE not in the scenario, two events acting on the same target at overlapping
times. Kept apart from ``tools.scenario`` (which re-exports :class:`Faults`) so that the catalogue of
``tools.faults`` stays the one place fault parameters are checked.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from tools.faults import FaultError, FaultRequest, conflicts, request

TIMING_KEYS = ("fault", "start_s", "duration_s")


@dataclass(frozen=True)
class Faults:
    """Injected faults: lost SDR buffers (fraction of rx() captures), MAVLink outages (start, duration s) and the
    fault timeline ``events`` (:class:`tools.faults.FaultRequest`, in start order; the outages are among them as
    ``onboard_link_down`` events)."""

    sdr_buffer_loss: float = 0.0
    mavlink_outages: tuple[tuple[float, float], ...] = ()
    events: tuple[FaultRequest, ...] = ()

    def __post_init__(self):
        if self.mavlink_outages and not any(e.fault == "onboard_link_down" for e in self.events):
            object.__setattr__(self, "events", tuple(sorted(
                (*self.events, *_outage_events(self.mavlink_outages)), key=lambda e: e.start_s)))


def _outage_events(outages) -> list[FaultRequest]:
    return [FaultRequest("onboard_link_down", float(s), float(d), {}, "scenario", f"mavlink_outages[{i}]")
            for i, (s, d) in enumerate(outages)]


def parse_faults(t: Any, ue_ids: tuple[str, ...]) -> Faults:
    """``[faults]`` from a ``tools.scenario._Table`` (its typed getters raise ``ScenarioError`` with the key)."""
    outages = []
    raw = t.raw("mavlink_outages", [])
    if not isinstance(raw, list):
        raise t.error("mavlink_outages", "must be an array of [start_s, duration_s] pairs")
    for i, pair in enumerate(raw):
        start, dur = t._vector(f"mavlink_outages[{i}]", pair, 2)
        if start < 0 or dur <= 0:
            raise t.error(f"mavlink_outages[{i}]", "start must be ≥ 0 and duration > 0")
        outages.append((start, dur))
    loss = t.number("sdr_buffer_loss", 0.0, lo=0.0, hi=0.9, why="fraction of rx() buffers lost")
    events: list[tuple[str, FaultRequest]] = [(f"faults.mavlink_outages[{i}]", e)
                                              for i, e in enumerate(_outage_events(outages))]
    for et in t.tables("event"):
        data = dict(et.data)
        et.used.update(data)
        params = {k: v for k, v in data.items() if k not in TIMING_KEYS}
        if "fault" not in data:
            raise et.error("fault", "is required (the fault's name, docs/faults.md)")
        if "start_s" not in data:
            raise et.error("start_s", "is required (sim time, s, at which the fault starts)")
        try:
            req = request(data["fault"], params, start_s=data["start_s"], duration_s=data.get("duration_s"),
                          source="scenario", ue_ids=ue_ids)
        except FaultError as exc:
            raise et.error(exc.key, exc.reason) from None
        events.append((et.path, req))
    for i, (key_b, b) in enumerate(events):
        for key_a, a in events[:i]:
            if conflicts(a, b):
                end = "the end" if a.duration_s is None else f"{a.end_s:g} s"
                raise t.error(key_b.removeprefix("faults."),
                              f"{b.fault} at {b.start_s:g} s overlaps {key_a} ({a.fault} {a.start_s:g} s – {end}) "
                              "on the same target: give them disjoint times")
    t.finish()
    ordered = tuple(e for _, e in sorted(events, key=lambda ke: ke[1].start_s))
    return Faults(sdr_buffer_loss=loss, mavlink_outages=tuple(outages), events=ordered)
