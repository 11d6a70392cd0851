"""``hil figure cdf rural|urban``: the localisation-error CDF of paper §V-C, Fig. "CDF of the localisation error".

The proposed method (Alg. 2, ``estimates.mean_shift``), the physics estimator (``estimates.path_loss``) and the two
baselines on the same flights: each flight is a ``hil run`` of ``rural_4ue`` / ``urban_4ue`` at one seed (or a run
directory given with ``--runs``). A run whose onboard flew the baselines (mission ``[baselines] methods``:
summary.json ``estimates.aoa`` / ``.tdoa``, ``onboard.baseline_flight``) gives its in-flight estimates; for any other
run they are computed after the flight: from world.mcap's captures and 10 Hz UAV truth, at each capture's first SRS
occasion, the world's own array (``tools.world_baselines``: same calibration draw, per-slot noise) synthesises the
40 MHz SRS from the run's own scene, and ``onboard.baselines.BaselineLocaliser`` localises every UE (its pose input:
the truth interpolated at the occasion). Writes OUT/cdf-SCENE.json (errors, ALE, σ, CDF points, the paper's
values, the assumptions) and OUT/cdf-SCENE.png (the four CDFs, the paper's ALEs as markers). docs/baselines.md.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

SCENES = {"rural": "rural_4ue", "urban": "urban_4ue"}
#: §V-C: ALE / σ (m) of the proposed method, AoA (Scazzoli et al.) and TDoA (Esrafilian et al.)
PAPER = {"rural": {"proposed": (6.1, 5.1), "aoa": (11.5, 7.1), "tdoa": (12.6, 7.4)},
         "urban": {"proposed": (7.1, 7.4), "aoa": (11.6, 8.7), "tdoa": (13.8, 7.5)}}  # fmt: skip
METHODS = ("proposed", "physics", "aoa", "tdoa")


def fly(scenario_name: str, seed: int, out: Path) -> Path:
    """One ``hil run`` (lockstep, no I/Q in flight.mcap) into ``out`` unless its summary.json exists."""
    if not (out / "summary.json").exists():
        cmd = [sys.executable, "-m", "tools.cli", "run", scenario_name, "--seed", str(seed), "--out", str(out),
               "--no-iq", "--quiet"]  # fmt: skip
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return out


def _truth(world: Path):
    from tools.worldlog import iter_topic

    # the two topics alone: reading every topic parsed each MAVLink message too (15 % of a rural flight's baselines)
    caps = [v for _, _, v in iter_topic(world, "/captures")]
    states = [v for _, _, v in iter_topic(world, "/uav/state")]
    states.sort(key=lambda s: s["t"])
    return caps, states


def _pose_at(states, times, t):
    from rf_emulator.pose import UavPose

    i = int(np.clip(np.searchsorted(times, t) - 1, 0, len(states) - 2))
    a, b = states[i], states[i + 1]
    f = float(np.clip((t - a["t"]) / max(b["t"] - a["t"], 1e-9), 0.0, 1.0))

    def lin(k):
        return a[k] + f * (b[k] - a[k])

    def ang(k):
        return a[k] + f * math.remainder(b[k] - a[k], 2 * math.pi)

    pos = np.array([lin("east"), lin("north"), lin("up")])
    vel = np.array([lin("v_east"), lin("v_north"), lin("v_up")])
    return UavPose(position_enu=pos, velocity_enu=vel, roll=ang("roll"), pitch=ang("pitch"), yaw=ang("yaw"))


def flown_scenario(run: Path):
    """The scenario a run flew (its ``scenario.toml`` copy, else the shipped one named in its summary) at its seed."""
    from tools import scenario as sc_mod

    summary = json.loads((run / "summary.json").read_text())
    flown = run / "scenario.toml"  # hil run's copy of what it flew (extends merged, seed included)
    return (sc_mod.load(str(flown)) if flown.is_file() else sc_mod.load(summary["scenario"])).with_seed(
        int(summary["seed"]))


def array_settings(scenario, args) -> dict:
    """The array of the figure: the options given, else the mission's ``[baselines.aoa]`` and the scenario's
    ``[radio.array]`` (what an in-flight run flew)."""
    from onboard.mission_config import MissionConfig

    aoa = MissionConfig.from_dict(scenario.mission_dict(), source=scenario.source).baselines.aoa
    spec = scenario.radio.array

    def pick(name, default):
        v = getattr(args, name, None)
        return default if v is None else v

    return {"geometry": pick("geometry", aoa.geometry), "elements": pick("elements", aoa.elements),
            "spacing_m": pick("spacing_m", aoa.spacing_m), "phase_error_deg": pick("phase_error_deg",
            spec.phase_error_deg), "gain_error_db": pick("gain_error_db", spec.gain_error_db),
            "power_offset_db": pick("power_offset_db", spec.power_offset_db)}  # fmt: skip


def baselines_for_run(run: Path, args, slots=None) -> dict[str, dict[str, float]]:
    """{ue_id: {"aoa": error_m, "tdoa": error_m, "n": windows}} of one flown run, computed after the flight.

    The world's own array (``tools.world_baselines.build_receiver``: same calibration draw, same per-slot noise as an
    in-flight run of that seed) synthesises the first SRS occasion of every ``capture_step``-th capture above 5 m
    at the truth pose (10 Hz, interpolated), or, with ``slots``, exactly the occasions of those absolute slots."""
    from onboard.baseline_config import AoaConfig, BaselinesConfig
    from onboard.baselines import BaselineLocaliser
    from tools.world import build_rf_scene, streams
    from tools.world_baselines import build_receiver, noise_rng

    summary = json.loads((run / "summary.json").read_text())
    scenario = flown_scenario(run)
    scene = build_rf_scene(scenario, streams(scenario)["scene"])
    a = array_settings(scenario, args)
    rx = build_receiver(scenario, scene, **a)
    cfg = BaselinesConfig(methods=("aoa", "tdoa"), aoa=AoaConfig(a["geometry"], a["elements"], a["spacing_m"]))
    loc = BaselineLocaliser(cfg, {st.ue.ue_id: st.cfg for st in scene._states}, scene.carrier_hz,
                            ue_z_m=float(np.mean([u.path[0][3] for u in scenario.ues])))  # fmt: skip
    caps, states = _truth(run / "world.mcap")
    times = np.array([s["t"] for s in states])
    cfg0 = next(iter(rx.configs.values()))
    spf = 10 * 2**cfg0.mu
    if slots is not None:
        ks = sorted({int(k) for k in slots})
    else:
        ks = []
        for cap in caps[:: max(args.capture_step, 1)]:
            k = rx.first_occasion(cap["t_start"])
            if rx.symbol_start_s(k, cfg0.start_symbol) <= cap["t_start"] + cap["duration_s"]:
                ks.append(k)
    for k in ks:
        t_occ = rx.symbol_start_s(k, cfg0.start_symbol)
        pose = _pose_at(states, times, t_occ)
        if slots is None and pose.position_enu[2] < 5.0:  # on the ground: not part of the search
            continue
        y, t_win = rx.occasion(k, pose, rng=noise_rng(scenario.seed, k))
        loc.add(y, t_win, rx.cp_samples(cfg0.start_symbol), k % spf, k // spf, pose.position_enu,
                (pose.roll, pose.pitch, pose.yaw))  # fmt: skip
    out = {}
    for u in summary["ues"]:
        est = loc.estimate(u["id"])
        tr = np.array([u["true"]["east"], u["true"]["north"]])
        out[u["id"]] = {m: float(np.hypot(*(np.array(est[m]) - tr))) for m in ("aoa", "tdoa") if m in est}
        out[u["id"]]["n"] = len(loc.rows[u["id"]])
        out[u["id"]]["position"] = {m: [float(v) for v in est[m]] for m in est}
    return out


def in_flight(summary: dict) -> dict[str, dict[str, float]] | None:
    """{ue_id: {"aoa": error_m, "tdoa": error_m, "n": windows}} of a run whose onboard flew the baselines
    (summary.json ``estimates.aoa`` / ``.tdoa``), else None."""
    if not any(m in (u.get("estimates") or {}) for u in summary["ues"] for m in ("aoa", "tdoa")):
        return None
    out = {}
    for u in summary["ues"]:
        e = u.get("estimates") or {}
        out[u["id"]] = {m: e[m]["error_m"] for m in ("aoa", "tdoa") if m in e}
        out[u["id"]]["n"] = max([e[m].get("windows", 0) for m in ("aoa", "tdoa") if m in e] or [0])
    return out


def stats(errors) -> dict:
    e = np.sort(np.asarray(errors, float))
    if not len(e):
        return {"n": 0}
    return {"n": int(len(e)), "ale_m": float(e.mean()), "std_m": float(e.std(ddof=1)) if len(e) > 1 else 0.0,
            "median_m": float(np.median(e)), "cdf": [[float(x), (i + 1) / len(e)] for i, x in enumerate(e)]}


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    colours = {"proposed": "C0", "physics": "C2", "aoa": "C1", "tdoa": "C3"}
    labels = {"proposed": "proposed (Alg. 2)", "physics": "physics estimator", "aoa": "AoA triangulation",
              "tdoa": "motion-based TDoA"}  # fmt: skip
    for m in METHODS:
        s = result["methods"][m]
        if s["n"]:
            c = np.array(s["cdf"])
            ax.step(c[:, 0], c[:, 1], where="post", color=colours[m],
                    label=f"{labels[m]}: ALE {s['ale_m']:.1f} m, σ {s['std_m']:.1f}")
        if m in result["paper"]:
            ale = result["paper"][m]["ale_m"]
            ax.axvline(ale, color=colours[m], ls=":", lw=1)
            ax.plot([ale], [0.5], marker="D", color=colours[m], ls="none")
    ax.plot([], [], "kD:", label="paper ALE (§V-C)")
    ax.set_xlabel("localisation error (m)")
    ax.set_ylabel("CDF")
    ax.set_ylim(0, 1)
    ax.set_xlim(left=0)
    ax.grid(alpha=0.3)
    ax.set_title(f"{result['scene']}: {result['flights']} flights × {result['ues_per_flight']} UEs")
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(args) -> int:
    scene = args.scene
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = range(args.seed, args.seed + args.flights)
    runs = [Path(r) for r in args.runs] if args.runs else [
        fly(SCENES[scene], s, out / "runs" / f"{SCENES[scene]}-seed{s}") for s in seeds]
    errors = {m: [] for m in METHODS}
    per_run = []
    for r in runs:
        summary = json.loads((r / "summary.json").read_text())
        base = in_flight(summary)  # the onboard's own, when the run flew them ([baselines] methods)
        source = "in-flight" if base is not None else "post-hoc"
        if base is None:
            base = baselines_for_run(r, args)
        rec = {"run": r.name, "seed": summary["seed"], "baselines": source, "ues": {}}
        for u in summary["ues"]:
            e = {"proposed": (u.get("estimates", {}).get("mean_shift") or {}).get("error_m"),
                 "physics": (u.get("estimates", {}).get("path_loss") or {}).get("error_m"),
                 **{m: base[u["id"]].get(m) for m in ("aoa", "tdoa")}}  # fmt: skip
            for m, v in e.items():
                if v is not None:
                    errors[m].append(v)
            rec["ues"][u["id"]] = e
        per_run.append(rec)
    result = {
        "figure": "cdf", "scene": scene, "scenario": SCENES[scene], "flights": len(runs),
        "ues_per_flight": len(per_run[0]["ues"]) if per_run else 0,
        "methods": {m: stats(errors[m]) for m in METHODS},
        "paper": {m: {"ale_m": a, "std_m": s} for m, (a, s) in PAPER[scene].items()},
        "assumptions": {
            "wideband": "40 MHz SRS: C_SRS 25 (104 RBs, 37.44 MHz), K_TC 2, 106-RB grid, 61.44 MS/s (FFT 2048)",
            "array": array_settings(flown_scenario(runs[0]), args) if runs else {},
            "occasions": f"post-hoc: the first SRS occasion of every {args.capture_step}. capture above 5 m; "
                         "in-flight: the first occasion of every capture while the mission collects",
            "pose": "post-hoc: UAV truth at 10 Hz interpolated to the occasion; in-flight: the vehicle's telemetry",
            "ue_clock": "0.05 ppm drift, TA update every 0.5 s (unknown to the TDoA fit)",
        },
        "runs": per_run,
    }
    (out / f"cdf-{scene}.json").write_text(json.dumps(result, indent=1))
    plot(result, out / f"cdf-{scene}.png")
    for m in METHODS:
        s = result["methods"][m]
        paper = PAPER[scene].get(m)
        ref = f"   paper {paper[0]:.1f} / {paper[1]:.1f}" if paper else ""
        if s["n"]:
            print(f"{m:<9} n={s['n']:<4} ALE {s['ale_m']:6.2f} m  σ {s['std_m']:6.2f} m{ref}")
    print(f"wrote {out / f'cdf-{scene}.json'} and {out / f'cdf-{scene}.png'}")
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hil figure cdf", description=__doc__.split("\n\n")[0])
    p.add_argument("scene", choices=sorted(SCENES))
    p.add_argument("--flights", type=int, default=20, help="flights (seeds) to fly (default 20)")
    p.add_argument("--seed", type=int, default=1, help="first seed (default 1)")
    p.add_argument("--runs", nargs="+", default=None, metavar="RUN_DIR", help="use these flown runs instead")
    p.add_argument("--out", default="figures", help="output directory (default figures/)")
    p.add_argument("--geometry", choices=("uca", "ula"), default=None, help="default: the mission's [baselines.aoa]")
    p.add_argument("--elements", type=int, default=None)
    p.add_argument("--spacing-m", type=float, default=None)
    p.add_argument("--phase-error-deg", type=float, default=None,
                   help="σ of the array's uncalibrated phases (default: the scenario's [radio.array], 5)")
    p.add_argument("--gain-error-db", type=float, default=None, help="σ of its uncalibrated gains (default 0.5)")
    p.add_argument("--power-offset-db", type=float, default=None, help="wideband SRS power over the narrowband's")
    p.add_argument("--capture-step", type=int, default=1, help="use every N-th capture (default 1)")
    return p


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    if args.flights < 1:
        parser().error("--flights must be >= 1")
    return run(args)


if __name__ == "__main__":
    raise SystemExit(main())
