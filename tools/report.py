"""`hil report DIR...`: a picture per run and the CDF of localisation error across runs (PNG).

Per run directory (what ``hil run --out DIR`` wrote: ``summary.json``, ``world.mcap``, ``flight.mcap``):
``DIR/report.png`` shows the area, obstacles and gNB, the UAV's true track, the true UE positions and both
estimates of each UE (mean-shift of Alg. 2 and the path-loss fit, the latter with its 95 % uncertainty ellipse),
and one small map per UE of its normalised SRS metric γ̃ along the track, as in the paper's power-map figure
(Fig. 10). Across all the runs given, ``--out FILE`` (default ``error_cdf.png`` in the current directory) is the
empirical CDF of the localisation error per estimator, as the paper's CDF figure (Fig. 8).

Everything is drawn in the scenario's ENU frame (metres about the scenario origin); the onboard log's
positions, which are about the mission origin, are shifted by ``summary["mission_origin_enu"]``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

ESTIMATORS = ("mean_shift", "path_loss")
LABELS = {"mean_shift": "mean-shift (Alg. 2)", "path_loss": "path-loss fit"}
CHI2_2DOF_95 = 5.991  # 95 % quantile of χ² with 2 degrees of freedom


def _mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def load_run(run_dir: Path) -> dict[str, Any]:
    """A run directory's summary, UAV track (ENU), map scene and per-UE measurements (scenario ENU)."""
    run_dir = Path(run_dir)
    summary_path = run_dir / "summary.json"
    if not summary_path.is_file():
        raise FileNotFoundError(f"{run_dir}: no summary.json (is it a `hil run --out` directory?)")
    summary = json.loads(summary_path.read_text())
    run: dict[str, Any] = {"dir": run_dir, "summary": summary, "track": np.zeros((0, 3)), "scene": None,
                           "measurements": {}}
    world = run_dir / "world.mcap"
    if world.is_file():
        from tools.worldlog import iter_topic

        track = [(m["east"], m["north"], m["up"]) for _, _, m in iter_topic(world, "/uav/state")]
        run["track"] = np.array(track, dtype=float).reshape(-1, 3)
        for _, _, m in iter_topic(world, "/map"):
            run["scene"] = m
    flight = run_dir / "flight.mcap"
    off = summary.get("mission_origin_enu", [0.0, 0.0, 0.0])
    if flight.is_file():
        from onboard.log import iter_topic as flight_topic

        per_ue: dict[str, list[tuple[float, float, float, int]]] = {}
        for _, msg in flight_topic(flight, "/measurements"):
            for m in msg.get("measurements", []):
                if m.get("east") is None:
                    continue
                per_ue.setdefault(str(m["ue_id"]), []).append(
                    (float(m["east"]) + off[0], float(m["north"]) + off[1], float(m["gamma_db"]), int(m["antenna"])))
        run["measurements"] = {k: np.array(v) for k, v in per_ue.items()}
    return run


def ellipse(cov: Any, k2: float = CHI2_2DOF_95, n: int = 72) -> np.ndarray | None:
    """Points (n, 2) of the ellipse x' C⁻¹ x = k2 of a 2×2 covariance, or None when it is not usable."""
    try:
        c = np.asarray(cov, dtype=float).reshape(2, 2)
    except (TypeError, ValueError):
        return None
    if not np.all(np.isfinite(c)):
        return None
    w, v = np.linalg.eigh(0.5 * (c + c.T))
    if np.any(w <= 0):
        return None
    a = np.linspace(0, 2 * np.pi, n)
    circle = np.stack([np.cos(a), np.sin(a)])
    return (v @ (np.sqrt(k2 * w)[:, None] * circle)).T


def best_antenna_gamma(meas: np.ndarray) -> np.ndarray:
    """Rows (east, north, γ̃) with the best antenna per position (§IV-E eq. antenna selection), normalised."""
    if meas.size == 0:
        return np.zeros((0, 3))
    keys: dict[tuple[float, float], float] = {}
    for e, n, g, _ in meas:
        k = (round(e, 3), round(n, 3))
        keys[k] = max(keys.get(k, -np.inf), g)
    arr = np.array([(e, n, g) for (e, n), g in keys.items()])
    lin = 10 ** (arr[:, 2] / 20)  # γ (dB) of an amplitude-like metric
    arr[:, 2] = lin / lin.max()
    return arr


def plot_run(run: dict[str, Any], path: Path) -> Path:
    """Draw one run's picture to ``path`` (PNG)."""
    plt = _mpl()
    s = run["summary"]
    ues = s.get("ues", [])
    n_maps = len(ues)
    cols = min(3, max(1, n_maps))
    rows_maps = math.ceil(n_maps / cols) if n_maps else 0
    fig = plt.figure(figsize=(4.2 * cols + 6.5, max(6.5, 3.6 * rows_maps)))
    gs = fig.add_gridspec(max(1, rows_maps), cols + 2)
    ax = fig.add_subplot(gs[:, :2])
    _draw_map(ax, run)
    for i, ue in enumerate(ues):
        a = fig.add_subplot(gs[i // cols, 2 + i % cols])
        _draw_power_map(a, run, ue)
    mission_s = s.get("mission_time_s") or float("nan")
    n_ok = sum(bool(u.get("identified")) for u in ues)
    title = f"{s.get('scenario', '?')} seed {s.get('seed', '?')}: mission {mission_s:.0f} s, {n_ok}/{len(ues)} found"
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _draw_scene(ax, scene: dict | None) -> None:
    if not scene:
        return
    for ent in scene.get("entities", []):
        eid = ent.get("id", "")
        if eid == "area":
            for line in ent.get("lines", []):
                pts = np.array([(p["x"], p["y"]) for p in line["points"]] + [(line["points"][0]["x"],
                                                                            line["points"][0]["y"])])
                ax.plot(pts[:, 0], pts[:, 1], color="tab:green", lw=1.5, label="search area")
        elif eid.startswith("obstacle/"):
            for tri in ent.get("triangles", []):
                pts = np.array([(p["x"], p["y"]) for p in tri["points"]])
                if len(pts):
                    from scipy.spatial import ConvexHull

                    try:
                        hull = pts[ConvexHull(pts).vertices]
                    except Exception:  # degenerate footprint
                        continue
                    ax.fill(hull[:, 0], hull[:, 1], color="0.6", alpha=0.6, lw=0)
        elif eid == "gnb":
            for cube in ent.get("cubes", []):
                p = cube["pose"]["position"]
                ax.plot(p["x"], p["y"], "^", color="tab:red", ms=9, label="gNB")


def _draw_map(ax, run: dict[str, Any]) -> None:
    s = run["summary"]
    _draw_scene(ax, run.get("scene"))
    tr = run["track"]
    if len(tr):
        ax.plot(tr[:, 0], tr[:, 1], color="0.3", lw=0.8, label="UAV track (truth)")
    for ue in s.get("ues", []):
        t = ue["true"]
        ax.plot(t["east"], t["north"], "o", mfc="none", mec="tab:blue", ms=10)
        ax.annotate(ue["id"], (t["east"], t["north"]), textcoords="offset points", xytext=(6, 6), fontsize=8)
        for est, marker, colour in (("mean_shift", "x", "tab:purple"), ("path_loss", "+", "tab:orange")):
            e = (ue.get("estimates") or {}).get(est)
            if not e:
                continue
            ax.plot(e["east"], e["north"], marker, color=colour, ms=9, mew=2)
            ax.plot([t["east"], e["east"]], [t["north"], e["north"]], color=colour, lw=0.6, alpha=0.7)
            el = ellipse(e.get("cov")) if e.get("cov") is not None else None
            if el is not None:
                ax.plot(e["east"] + el[:, 0], e["north"] + el[:, 1], color=colour, lw=0.8, alpha=0.8)
    ax.plot([], [], "o", mfc="none", mec="tab:blue", label="UE (truth)")
    ax.plot([], [], "x", color="tab:purple", mew=2, label=LABELS["mean_shift"])
    ax.plot([], [], "+", color="tab:orange", mew=2, label=LABELS["path_loss"] + " (95 % ellipse)")
    handles, labels = ax.get_legend_handles_labels()
    uniq = dict(zip(labels, handles))
    ax.legend(uniq.values(), uniq.keys(), loc="upper right", fontsize=7)
    # frame the area, the track and the UEs (a distant gNB would shrink everything else to a dot)
    pts = [tr[:, :2]] if len(tr) else []
    pts += [np.array([[u["true"]["east"], u["true"]["north"]] for u in s.get("ues", [])]).reshape(-1, 2)]
    for u in s.get("ues", []):
        for e in (u.get("estimates") or {}).values():
            pts.append(np.array([[e["east"], e["north"]]]))
    allp = np.concatenate(pts) if pts else np.zeros((0, 2))
    if len(allp):
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        pad = 0.1 * float(max(hi - lo)) + 5.0
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.grid(alpha=0.3)


def _draw_power_map(ax, run: dict[str, Any], ue: dict[str, Any]) -> None:
    meas = run["measurements"].get(str(ue["id"]), np.zeros((0, 4)))
    g = best_antenna_gamma(meas)
    tr = run["track"]
    if len(tr):
        ax.plot(tr[:, 0], tr[:, 1], color="0.8", lw=0.5)
    if len(g):
        sc = ax.scatter(g[:, 0], g[:, 1], c=g[:, 2], s=9, cmap="viridis", vmin=0, vmax=1)
        ax.figure.colorbar(sc, ax=ax, fraction=0.046, pad=0.02, label="γ̃")
    t = ue["true"]
    ax.plot(t["east"], t["north"], "o", mfc="none", mec="tab:cyan", ms=9, mew=2)
    e = (ue.get("estimates") or {}).get("mean_shift")
    if e:
        ax.plot(e["east"], e["north"], "x", color="tab:purple", ms=9, mew=2)
    err = (e or {}).get("error_m")
    ax.set_title(f"{ue['id']} ({ue.get('placement', '')}): {len(g)} pts"
                 + (f", err {err:.1f} m" if err is not None else ""), fontsize=9)
    ax.set_aspect("equal", adjustable="datalim")
    ax.tick_params(labelsize=7)


def errors(runs: list[dict[str, Any]]) -> dict[str, list[float]]:
    """Localisation errors (m) per estimator over every UE of every run (UEs never found are left out)."""
    out: dict[str, list[float]] = {k: [] for k in ESTIMATORS}
    for run in runs:
        for ue in run["summary"].get("ues", []):
            for k in ESTIMATORS:
                e = (ue.get("estimates") or {}).get(k)
                if e and e.get("error_m") is not None:
                    out[k].append(float(e["error_m"]))
    return out


def plot_cdf(runs: list[dict[str, Any]], path: Path) -> Path:
    """Empirical CDF of the localisation error per estimator, with the mean (ALE of §V-C) in the legend."""
    plt = _mpl()
    errs = errors(runs)
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for k, v in errs.items():
        if not v:
            continue
        x = np.sort(np.asarray(v))
        y = np.arange(1, len(x) + 1) / len(x)
        ax.step(x, y, where="post", label=f"{LABELS[k]}: mean {x.mean():.1f} m, std {x.std():.1f} m (n = {len(x)})")
    ax.set_xlabel("localisation error (m)")
    ax.set_ylabel("CDF")
    ax.set_ylim(0, 1.02)
    ax.set_xlim(left=0)
    ax.grid(alpha=0.3)
    names = sorted({str(r["summary"].get("scenario")) for r in runs})
    ax.set_title(f"{', '.join(names)}: {len(runs)} run(s)")
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="hil report", description=__doc__.split("\n\n")[0])
    parser.add_argument("dirs", nargs="+", type=Path, help="run directories written by `hil run --out`")
    parser.add_argument("--out", type=Path, default=Path("error_cdf.png"), help="the CDF picture (PNG)")
    parser.add_argument("--no-runs", action="store_true", help="only the CDF, no picture per run")
    args = parser.parse_args(argv)
    runs = []
    for d in args.dirs:
        try:
            runs.append(load_run(d))
        except (FileNotFoundError, json.JSONDecodeError, ValueError) as exc:
            print(f"hil report: {exc}", file=sys.stderr)
            return 2
    for run in runs:
        if not args.no_runs:
            p = plot_run(run, run["dir"] / "report.png")
            print(f"{p}")
    p = plot_cdf(runs, args.out)
    print(f"{p}")
    errs = errors(runs)
    for k, v in errs.items():
        if v:
            print(f"{LABELS[k]}: mean error {np.mean(v):.2f} m over {len(v)} UE estimates")
    return 0
