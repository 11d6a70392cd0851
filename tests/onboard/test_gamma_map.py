"""Per UE, its γ map (onboard.gamma_map) and how the ground-station telemetry carries it."""

from __future__ import annotations

import json

import numpy as np

from onboard.gamma_map import MAX_CELLS, GammaCells, GammaGrid
from onboard.gcs import MAX_DATAGRAM, GcsReceiver, GcsSender, status_message
from tests.onboard.test_gcs import _V, _ests


def test_grid_covers_the_area_with_a_margin():
    g = GammaGrid.for_area([(-40, -25), (40, -25), (40, 25), (-40, 25)])
    assert max(g.nx, g.ny) <= MAX_CELLS and g.cell_m == 3.0  # 80 m · 1.2 / 32
    assert g.east0 == -48.0 and g.north0 == -30.0
    assert g.east0 + g.nx * g.cell_m >= 48.0 and g.north0 + g.ny * g.cell_m >= 30.0


def test_cells_keep_each_cells_largest_gamma():
    g = GammaGrid(0.0, 0.0, 2.0, 4, 3)
    pos = np.array([[0.5, 0.5, 10], [1.5, 1.9, 10], [3.0, 0.1, 10], [7.9, 5.9, 10], [8.0, 1.0, 10],
                    [-0.1, 1.0, 10], [np.nan, 1.0, 10], [2.0, 2.0, 10]])
    gamma = np.array([-30.0, -20.0, -25.0, -10.0, 0.0, 5.0, 6.0, np.inf])
    # (0,0): max(-30, -20); (1,0): -25; (3,2): -10; x = 8 and x < 0 off the grid; NaN and ∞ left out
    assert g.cells(pos, gamma) == [[0, 0, -20.0], [1, 0, -25.0], [3, 2, -10.0]]
    assert g.cells(np.empty((0, 3)), np.empty(0)) == []


def test_telemetry_carries_the_maps_and_drops_them_first_when_too_big():
    grid = GammaGrid(-10.0, -10.0, 1.0, 20, 20)
    cells = {"UE1": [[1, 2, -31.5]], "UE2": []}
    m = status_message("status", 1, 5.0, "m", "PERIMETER", _V(), _ests(), gamma=(grid, cells))
    assert m["gamma_grid"] == {"east0": -10.0, "north0": -10.0, "cell_m": 1.0, "nx": 20, "ny": 20}
    assert m["ues"][0]["gamma_map"] == [[1, 2, -31.5]] and m["ues"][1]["gamma_map"] == []
    assert "gamma_grid" not in status_message("status", 1, 5.0, "m", "PERIMETER", _V(), _ests())
    rx = GcsReceiver("127.0.0.1:0")
    tx = GcsSender(rx.addr)
    try:
        assert tx.send(m)
        assert rx.receive(timeout=2.0)["ues"][0]["gamma_map"] == [[1, 2, -31.5]]
        huge = {"UE1": [[i % 20, i // 20, -30.123456789] for i in range(400)] * 20}
        big = status_message("status", 2, 6.0, "m", "PERIMETER", _V(), _ests(), gamma=(grid, huge))
        assert len(json.dumps(big)) > MAX_DATAGRAM
        assert tx.send(big)
        got = rx.receive(timeout=2.0)
        assert "gamma_grid" not in got and "gamma_map" not in got["ues"][0]
        assert got["ues"][0]["path_loss"] is not None  # the estimates themselves stay
    finally:
        tx.close()
        rx.close()


def test_incremental_cells_equal_the_whole_recomputation():
    """GammaCells folds in only new rows; after every growth step it equals GammaGrid.cells on all rows so far
    (NaN γ, positions off the grid and repeated cells included), and it starts again if the arrays shrink."""
    grid = GammaGrid.for_area([(-50, -40), (50, -40), (50, 40), (-50, 40)])
    rng = np.random.default_rng(3)
    pos = rng.uniform(-70, 70, (600, 3))
    g = rng.normal(-90, 8, 600)
    g[rng.random(600) < 0.05] = np.nan
    cells = GammaCells(grid)
    n = 0
    for step in (1, 7, 50, 0, 142, 400):
        n += step
        assert cells.update(pos[:n], g[:n]) == grid.cells(pos[:n], g[:n]), n
    assert cells.update(pos[:20], g[:20]) == grid.cells(pos[:20], g[:20])
