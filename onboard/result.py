"""``FlightResult``: what a flight produced (``Flight.run()``, flight.mcap ``/result``, the harness's summary)."""

from __future__ import annotations

from dataclasses import dataclass, field

from onboard.localise import UeEstimate

__all__ = ["FlightResult"]


@dataclass
class FlightResult:
    """What a flight produced (also logged as ``/result`` in flight.mcap, see :meth:`to_dict`).

    ``estimates``: ue_id → :class:`onboard.localise.UeEstimate` (mean-shift and path-loss estimates in local
    east/north m about the mission origin and lat/lon, fit covariance 2×2 m², found, n_measurements).
    ``mission_time_s``: vehicle time from arming to landed-and-disarmed (or to the end of the run).
    ``operator_actions``: every operator action ``{t, action, mode, by, detail}`` (``onboard.operator``);
    ``timeline``: ``{t, event, phase, detail}`` with event ``phase`` (each phase change), ``pause``, ``resume``,
    ``search_ended`` (an operator's RTL/LAND), in vehicle time — what the harness puts into summary.json.
    ``sdr_errors``: failed ``rx()`` calls; ``sdr_reopens``: SDR re-open attempts (``onboard.sdr_link``).
    """

    estimates: dict[str, UeEstimate]
    phase: str
    mission_time_s: float | None
    reason: str = ""
    missing: list[str] = field(default_factory=list)
    turns: int = 0
    buffers: int = 0
    buffers_lost: int = 0
    measurements: int = 0
    measurements_untagged: int = 0
    t_end: float | None = None
    refine_log: list = field(default_factory=list)
    operator_actions: list = field(default_factory=list)
    timeline: list = field(default_factory=list)
    sdr_errors: int = 0
    sdr_reopens: int = 0
    #: ``[baselines]``: per UE {n, aoa: {east, north, lat, lon}, tdoa: …} (onboard.baseline_flight); {} without
    baselines: dict = field(default_factory=dict)
    t_initial: float | None = None  # end of the perimeter scan (vehicle time, s): Algorithm 2's initial stage
    alg2_windows: dict = field(default_factory=dict)  # UE → (t_start, t_end, radius_m) of its refined stage

    @property
    def found(self) -> list[str]:
        return [u for u, e in self.estimates.items() if e.found]

    def to_dict(self) -> dict:
        return {
            "phase": self.phase, "mission_time_s": self.mission_time_s, "reason": self.reason,
            "missing": self.missing, "turns": self.turns, "buffers": self.buffers,
            "buffers_lost": self.buffers_lost, "measurements": self.measurements,
            "measurements_untagged": self.measurements_untagged, "t_end": self.t_end,
            "refine": [{"ue_id": u, "t_start": a, "t_end": b} for u, a, b in self.refine_log],
            "operator_actions": list(self.operator_actions), "timeline": list(self.timeline),
            "sdr_errors": self.sdr_errors, "sdr_reopens": self.sdr_reopens, "t_initial": self.t_initial,
            "alg2_windows": {u: list(w) for u, w in self.alg2_windows.items()},
            "estimates": {u: e.to_dict() for u, e in self.estimates.items()},
            **({"baselines": self.baselines} if self.baselines else {}),  # absent without [baselines]
        }  # fmt: skip

    @classmethod
    def from_dict(cls, d: dict) -> FlightResult:
        return cls(
            estimates={u: UeEstimate.from_dict(e) for u, e in d["estimates"].items()}, phase=d["phase"],
            mission_time_s=d["mission_time_s"], reason=d.get("reason", ""), missing=list(d.get("missing", [])),
            turns=d.get("turns", 0), buffers=d.get("buffers", 0), buffers_lost=d.get("buffers_lost", 0),
            measurements=d.get("measurements", 0), measurements_untagged=d.get("measurements_untagged", 0),
            t_end=d.get("t_end"),
            refine_log=[(r["ue_id"], r["t_start"], r["t_end"]) for r in d.get("refine", [])],
            operator_actions=list(d.get("operator_actions", [])), timeline=list(d.get("timeline", [])),
            sdr_errors=d.get("sdr_errors", 0), sdr_reopens=d.get("sdr_reopens", 0), t_initial=d.get("t_initial"),
            alg2_windows={u: tuple(w) for u, w in d.get("alg2_windows", {}).items()},
            baselines=dict(d.get("baselines", {})),
        )  # fmt: skip
