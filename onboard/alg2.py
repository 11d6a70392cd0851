"""Which measurements, kernel bandwidths and start Algorithm 2 uses at each stage of the mission (§IV-F).

The readings of ``localise.alg2`` (mission.toml; docs/mission.md, "Algorithm 2 by stage"):

- ``"paper"`` — the procedure of §IV-F, "UEs Localization", last paragraphs: *"the UAV first moves to the
  center of the designated polygonal search area and then executes an initial perimeter scan. The collected
  measurements are processed onboard in real time to provide a first coarse estimate for each UE position"*: the
  **initial** estimate uses the measurements up to the end of the perimeter scan with the kernel bandwidths of
  §V-A (*"half of the width and height of the spatial region of interest"*: ``localise.h_x_m``, ``h_y_m``), started
  at the strongest sample. *"The UAV then transitions to a refinement phase, during which it performs a
  small-scale, high-resolution search (typically hexagonal) centered around each preliminary estimate … This
  phase yields dense measurement clusters"*: the **refined** estimate of a UE uses the measurements of its own
  hexagon (from reaching its first vertex to completing it; the transit there is not part of the search
  pattern), the region of interest being that hexagon, so the bandwidths are half its width and height
  (h_x = R, h_y = (√3/2)·R for radius R), started at the initial estimate.
  Normalisation and γ_th (steps 3–4) apply within the selected measurements.
- ``"hexagon"`` — the refined estimate from the UE's own refinement, with the area's bandwidths (the §V-A sentence
  read as fixed for the whole mission), started at the strongest sample; the initial estimate as ``"paper"``.
- ``"all"`` — every measurement of the flight with the area's bandwidths, at every stage (Algorithm 2's
  "Require" line read literally: the per-antenna sequences of the whole flight).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["ALG2_READINGS", "Alg2Selection", "select"]

ALG2_READINGS = ("all", "paper", "hexagon")


@dataclass(frozen=True)
class Alg2Selection:
    """What Algorithm 2 runs on: a boolean mask over the UE's samples, (h_x, h_y) m, the start m̂⁽⁰⁾ (None: the
    strongest selected sample) and the stage name ("all", "initial" or "refined")."""

    mask: np.ndarray
    h: tuple[float, float]
    start: tuple[float, float] | None
    stage: str


def select(reading: str, t: np.ndarray, area_h: tuple[float, float], t_initial: float | None,
           refine: tuple[float, float, float] | None, initial: tuple[float, float] | None,
           min_measurements: int) -> Alg2Selection:  # fmt: skip
    """The stage's selection for one UE.

    Parameters
    ----------
    reading : one of :data:`ALG2_READINGS`
    t : (R,) s — the times of the UE's best-antenna samples
    area_h : (h_x, h_y) m — the area's bandwidths (§V-A)
    t_initial : s — when the perimeter scan ended (None: still flying it)
    refine : (t_start, t_end, radius_m) of the UE's refinement (t_end = inf while flying it), or None
    initial : (east, north) m — the UE's initial estimate (the refined stage's start), or None
    min_measurements : a refinement with fewer samples leaves the initial estimate standing
    """
    if reading not in ALG2_READINGS:
        raise ValueError(f"localise.alg2 must be one of {ALG2_READINGS}, got {reading!r}")
    t = np.asarray(t, dtype=float)
    every = np.ones(t.shape, bool)
    if reading == "all" or t_initial is None:
        return Alg2Selection(every, area_h, None, "all")
    initial_sel = Alg2Selection(t <= t_initial, area_h, None, "initial")
    if refine is None:
        return initial_sel
    t0, t1, radius = refine
    mask = (t >= t0) & (t <= t1)
    if int(mask.sum()) < min_measurements:
        return initial_sel
    if reading == "hexagon":
        return Alg2Selection(mask, area_h, None, "refined")
    h = (float(radius), float(radius) * math.sqrt(3.0) / 2.0)
    return Alg2Selection(mask, h, initial, "refined")
