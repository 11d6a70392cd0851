"""Per UE, its γ map: the identification metric γ̂ over the search area, for the ground station (docs/mission.md).

γ̂ (dB, 20·log₁₀|â|, paper §IV-D, Alg. 1) is the strength of a UE's de-spread SRS component at one occasion; Alg. 2
(§IV-E) keeps per occasion r the antenna with the largest γ̂ and weighs each UAV position by the normalised
γ̃[r] = γ[r] / max_r γ[r]. The map shows that field: the search area's bounding box (mission ENU, m, plus
:data:`MARGIN` of its size on each side) cut into at most :data:`MAX_CELLS` cells along its longer side, and per
cell the largest γ̂ (dB) of the UE's best-antenna occasions whose UAV position falls in it. Cells never visited are
absent (a sparse list), so the map costs what the flown track covers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MAX_CELLS = 32  # cells along the area's longer side
MARGIN = 0.1  # of the area's size, on each side
MIN_CELL_M = 1.0


@dataclass(frozen=True)
class GammaGrid:
    """The cells of the γ map: south-west corner ``(east0, north0)`` (mission ENU, m), square cells of
    ``cell_m`` metres, ``nx`` columns eastward and ``ny`` rows northward."""

    east0: float
    north0: float
    cell_m: float
    nx: int
    ny: int

    @classmethod
    def for_area(cls, polygon_enu, max_cells: int = MAX_CELLS) -> GammaGrid:
        """The grid over a search area's polygon (mission ENU, m)."""
        e = [float(p[0]) for p in polygon_enu]
        n = [float(p[1]) for p in polygon_enu]
        w, h = max(e) - min(e), max(n) - min(n)
        e0, n0 = min(e) - MARGIN * w, min(n) - MARGIN * h
        span = max(w, h) * (1 + 2 * MARGIN)
        cell = max(MIN_CELL_M, span / max_cells)
        nx = max(1, math.ceil(w * (1 + 2 * MARGIN) / cell))
        ny = max(1, math.ceil(h * (1 + 2 * MARGIN) / cell))
        return cls(round(e0, 3), round(n0, 3), round(cell, 3), nx, ny)

    def to_dict(self) -> dict:
        return {"east0": self.east0, "north0": self.north0, "cell_m": self.cell_m, "nx": self.nx, "ny": self.ny}

    def flat_cells(self, pos: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(flat cell index j·nx + i, γ̂) of the rows that fall on the grid with a finite γ̂."""
        i = np.floor((pos[:, 0] - self.east0) / self.cell_m)
        j = np.floor((pos[:, 1] - self.north0) / self.cell_m)
        ok = np.isfinite(i) & np.isfinite(j) & np.isfinite(g) & (i >= 0) & (i < self.nx) & (j >= 0) & (j < self.ny)
        return j[ok].astype(int) * self.nx + i[ok].astype(int), g[ok]

    def cells(self, pos: np.ndarray, gamma_db: np.ndarray) -> list[list[float]]:
        """The sparse map of one UE: ``[[i, j, γ_max dB], …]`` (column i east, row j north), from its occasions'
        UAV positions ``pos`` (R, ≥ 2; mission ENU, m) and γ̂ ``gamma_db`` (R,); positions off the grid or
        non-finite values are left out. Sorted by (j, i)."""
        pos, g = _rows(pos, gamma_db)
        if len(g) == 0 or len(pos) != len(g):
            return []
        flat, v = self.flat_cells(pos, g)
        if not flat.size:
            return []
        best = np.full(self.nx * self.ny, -np.inf)
        np.maximum.at(best, flat, v)
        idx = np.flatnonzero(np.isfinite(best))
        return [[int(k % self.nx), int(k // self.nx), round(float(best[k]), 1)] for k in idx]


def _rows(pos, gamma_db) -> tuple[np.ndarray, np.ndarray]:
    """Positions as (R, ≥ 2) and γ̂ as (R,) float arrays."""
    pos = np.asarray(pos, dtype=float).reshape(-1, np.shape(pos)[-1] if np.ndim(pos) > 1 else 2)
    return pos, np.asarray(gamma_db, dtype=float).reshape(-1)


class GammaCells:
    """:meth:`GammaGrid.cells` of one UE kept up to date as its samples grow (append-only arrays, as the
    localiser keeps them): each call folds in only the rows added since the last one and re-rounds only the cells
    whose maximum rose; the result equals ``grid.cells(pos, gamma_db)`` on the whole arrays."""

    def __init__(self, grid: GammaGrid):
        self.grid = grid
        self._best = np.full(grid.nx * grid.ny, -np.inf)
        self._n = 0
        self._cells: dict[int, list] = {}
        self._out: list[list] = []

    def update(self, pos: np.ndarray, gamma_db: np.ndarray) -> list[list[float]]:
        g = self.grid
        pos, gam = _rows(pos, gamma_db)
        if len(gam) != len(pos) or len(gam) < self._n:  # not the arrays this map has seen: start again
            self.__init__(g)
        if len(gam) == self._n:
            return list(self._out)
        flat, v = g.flat_cells(pos[self._n:], gam[self._n:])
        self._n = len(gam)
        if not flat.size:
            return list(self._out)
        before = self._best.copy()
        np.maximum.at(self._best, flat, v)
        changed = np.flatnonzero(self._best != before)
        if changed.size:
            for k in changed.tolist():
                self._cells[k] = [int(k % g.nx), int(k // g.nx), round(float(self._best[k]), 1)]
            self._out = [self._cells[k] for k in sorted(self._cells)]
        return list(self._out)
