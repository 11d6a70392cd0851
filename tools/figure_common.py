"""What the link-level figures of ``hil figure`` share: options, Wilson intervals, the trial campaign, outputs.

Trials run through the campaign engine (:func:`tools.campaign.run_tasks`) in chunks of ``--chunk`` trials; each
finished chunk is kept in ``OUT/trials/KEY.json`` with the digest of the code trials depend on
(:func:`tools.linklevel.trial_code_digest`), so running a figure again (or another
figure over the same trials: ``misid-diameter`` and ``sync-diameter`` share theirs) computes only what is missing.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from tools import campaign
from tools.linklevel import Chunk, LinkConfig, Trial, chunks_of, run_chunk, trial_code_digest

DIAMETERS_M = (100.0, 200.0, 500.0, 1000.0, 2000.0, 5000.0, 10000.0, 20000.0, 40000.0)


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float, float]:
    """Estimate k/n and its Wilson score interval (95 % by default); (nan, 0, 1) for n = 0."""
    if n <= 0:
        return float("nan"), 0.0, 1.0
    if k == 0:  # exactly 0 below (the formula leaves a rounding residue)
        return 0.0, 0.0, z * z / n / (1 + z * z / n)
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return p, max(0.0, centre - half), min(1.0, centre + half)


def add_arguments(parser: argparse.ArgumentParser, *, trials: int, noise: str) -> None:
    """Options every link-level figure takes."""
    parser.add_argument("--trials", type=int, default=trials, help=f"trials per point (default {trials})")
    parser.add_argument("--chunk", type=int, default=20, help="trials per campaign task (default 20, ≈0.2–0.6 s)")
    parser.add_argument("--out", type=Path, default=Path("figures"), help="output directory (default figures/)")
    parser.add_argument("--seed", type=int, default=0, help="base seed of every trial (default 0)")
    parser.add_argument("--snr-db", type=float, default=20.0,
                        help="relative noise: subband SNR of the strongest UE, dB (default 20)")
    parser.add_argument("--noise", choices=("relative", "physical", "both"), default=noise,
                        help=f"noise scale: relative to the strongest UE, physical (23 dBm UE, kTBF), or both "
                             f"(default {noise})")
    parser.add_argument("--jobs", type=int, default=1, help="local worker processes / LocalCluster workers")
    parser.add_argument("--engine", choices=("local", "dask"), default="local", help="campaign engine")
    parser.add_argument("--address", default=None, metavar="tcp://HOST:8786", help="Dask scheduler")
    parser.add_argument("--retries", type=int, default=2, help="extra attempts of a failed task (dask)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


def check_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    for name in ("trials", "chunk", "jobs"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1, got {getattr(args, name)}")


def noise_modes(args: argparse.Namespace) -> list[str]:
    return ["relative", "physical"] if args.noise == "both" else [args.noise]


def run_curves(configs: list[LinkConfig], points: list[dict[str, float]], args: argparse.Namespace
               ) -> dict[tuple[int, int], list[Trial]]:  # fmt: skip
    """Every configuration at every point, ``args.trials`` trials each → {(config index, point index): trials}."""
    cache = Path(args.out) / "trials"
    cache.mkdir(parents=True, exist_ok=True)
    code = trial_code_digest()
    found: dict[str, list[dict]] = {}
    owner: dict[str, int] = {}
    todo: list[Chunk] = []
    all_chunks: list[tuple[int, Chunk]] = []
    for ci, cfg in enumerate(configs):
        for ch in chunks_of(cfg, points, args.trials, args.chunk):
            all_chunks.append((ci, ch))
            owner[ch.key] = ci
            path = cache / f"{ch.key}.json"
            if path.is_file():
                try:
                    rec = json.loads(path.read_text())
                    if rec.get("code") == code:
                        found[ch.key] = rec["trials"]
                        continue
                except (json.JSONDecodeError, KeyError):
                    pass
            todo.append(ch)
    say: Callable[[str], None] = (lambda s: None) if args.quiet else print
    say(f"{len(all_chunks)} chunks of ≤ {args.chunk} trials, {len(all_chunks) - len(todo)} already done ({code})")
    t0, done = time.monotonic(), 0

    def on_result(ch: Chunk, rows: list[dict[str, Any]]) -> None:
        nonlocal done
        done += 1
        found[ch.key] = rows
        (cache / f"{ch.key}.json").write_text(json.dumps({"code": code, "trials": rows}))
        el = time.monotonic() - t0
        if done % max(1, len(todo) // 20) == 0 or done == len(todo):
            say(f"[{done}/{len(todo)}] {el:.0f} s elapsed, ~{el / done * (len(todo) - done):.0f} s left")

    campaign.run_tasks(run_chunk, todo, on_result, engine=args.engine, jobs=args.jobs, retries=args.retries,
                       address=args.address, log=say)  # fmt: skip
    out: dict[tuple[int, int], list[Trial]] = {}
    for ci, ch in sorted(all_chunks, key=lambda x: (x[0], x[1].index, x[1].first)):
        out.setdefault((ci, ch.index), []).extend(Trial.from_dict(r) for r in found[ch.key])
    return out


def misid_summary(trials: list[Trial]) -> dict[str, Any]:
    """P(misidentification) per measurement of the first accepted occasion, Wilson 95 %, and the counts."""
    n = sum(len(t.labels) for t in trials)
    k = sum(t.n_misid for t in trials)
    p, lo, hi = wilson(k, n)
    acq = sum(t.acquired for t in trials)
    pa, la, ha = wilson(len(trials) - acq, len(trials))
    return {"p_misid": p, "ci95": [lo, hi], "n_measurements": n, "n_misidentified": k, "trials": len(trials),
            "p_no_sync": pa, "no_sync_ci95": [la, ha]}


def sync_summary(trials: list[Trial], m_th: float = 0.6) -> dict[str, Any]:
    """M[n0] per trial (the receiver's at the first accepted occasion, else the capture's peak smoothed metric):
    mean, median, 10/90 % quantiles, and P(M[n0] < M_th) with its Wilson interval."""
    m = np.array([t.m_n0 if t.acquired else t.m_peak for t in trials])
    below = int(np.sum(m < m_th))
    p, lo, hi = wilson(below, len(m))
    acq = sum(t.acquired for t in trials)
    return {"m_n0_mean": float(m.mean()), "m_n0_median": float(np.median(m)),
            "m_n0_q10": float(np.quantile(m, 0.1)), "m_n0_q90": float(np.quantile(m, 0.9)),
            "p_below_m_th": p, "below_ci95": [lo, hi], "acquired": acq, "trials": len(m)}


def diameter_series(points: list[dict[str, Any]]):
    """The curves of a diameter figure: ``(u_b, noise, rows sorted by diameter)`` per (U_b, noise scale)."""
    for u, n in sorted({(r["u_b"], r["noise"]) for r in points}):
        yield u, n, sorted((r for r in points if r["u_b"] == u and r["noise"] == n), key=lambda r: r["diameter_m"])


def write_outputs(out: Path, name: str, data: dict[str, Any], fig) -> tuple[Path, Path]:
    """``OUT/NAME.json`` (indented, NaN as null) and ``OUT/NAME.png`` (150 dpi)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    js, png = out / f"{name}.json", out / f"{name}.png"
    js.write_text(json.dumps(_nan_to_none(data), indent=2) + "\n")
    fig.savefig(png, dpi=150, bbox_inches="tight")
    return js, png


def _nan_to_none(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _nan_to_none(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_nan_to_none(v) for v in x]
    return x


def pyplot():
    """matplotlib's pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt
