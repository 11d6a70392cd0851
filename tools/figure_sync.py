"""``hil figure sync-diameter``: the synchronisation metric M[n0] against the network diameter (paper §V-B).

U_b = 1, 2, 4, 8 UEs on one 1.44 MHz subband dropped uniformly over growing areas, equal transmit power, the TR 38.901
channel (the same trials as ``misid-diameter``: :mod:`tools.linklevel`). M[n0] of a trial is the receiver's metric at
its first accepted occasion (``Measurement.metric``), or, when nothing was acquired, the largest smoothed
band-filtered metric of the capture (what acquisition compared with M_th = 0.6). The paper says M[n0] stays well
above M_th up to 40 km even at U_b = 8; which noise that needs is the point of ``--noise both`` (the default):
relative to the strongest UE it holds, with a physical 23 dBm UE the link itself fails at long range.
"""

from __future__ import annotations

import argparse
from typing import Any

from tools import figure_common as fc
from tools.figure_misid import COLOURS, _channel_text, _noise_text, add_diameter_arguments, parse_diameter_arguments
from tools.linklevel import LinkConfig

M_TH = 0.6
PAPER = {
    "source": "sensing-uav-srs.tex §V-B (text; the figure has no data)",
    "claims": [{"u_b": 8, "m_n0_above": M_TH, "up_to_diameter_m": 40000.0,
                "text": "the synchronization metric M[n0] remains well above the detection threshold even for large "
                        "deployment diameters (up to 40 km) and highest multiplexing levels (U_b = 8)"}],
    "m_th": M_TH,
}


def sync(args: argparse.Namespace) -> dict[str, Any]:
    """Run sync-diameter; → the figure's data."""
    configs = [LinkConfig("diameter", u, noise=n, snr_db=args.snr_db, model=args.model, seed=args.seed)
               for n in fc.noise_modes(args) for u in args.u_b]
    points = [{"diameter_m": d} for d in args.diameters]
    res = fc.run_curves(configs, points, args)
    rows = [{"u_b": cfg.u_b, "noise": cfg.noise, **pt, **fc.sync_summary(res[(ci, pi)], M_TH)}
            for ci, cfg in enumerate(configs) for pi, pt in enumerate(points)]
    return {"figure": "sync-diameter", "noise": _noise_text(args), "channel": _channel_text(args.model),
            "m_th": M_TH, "bandwidth_hz": 1.44e6, "trials_per_point": args.trials, "seed": args.seed,
            "points": rows, "paper": PAPER}


def plot(data: dict[str, Any]):
    plt = fc.pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    styles = {"relative": "-", "physical": ":"}
    for u, n, rs in fc.diameter_series(data["points"]):
        x = [r["diameter_m"] / 1e3 for r in rs]
        ax.plot(x, [r["m_n0_median"] for r in rs], ls=styles[n], marker="o", ms=3, color=COLOURS[u],
                label=f"U_b = {u} ({n} noise), median")
        ax.fill_between(x, [r["m_n0_q10"] for r in rs], [r["m_n0_q90"] for r in rs], color=COLOURS[u], alpha=0.12)
    ax.axhline(M_TH, color="k", ls="--", lw=1, label="M_th = 0.6")
    ax.fill_between([0.1, 40.0], [M_TH] * 2, [1.0] * 2, color="tab:green", alpha=0.08,
                    label="paper: M[n0] > M_th to 40 km, U_b ≤ 8")
    ax.set_xscale("log")
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("network diameter (km)")
    ax.set_ylabel("M[n0] (median, 10–90 % band)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    ax.set_title(f"Synchronisation metric vs network diameter ({data['trials_per_point']} trials/point)", fontsize=9)
    return fig


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="hil figure sync-diameter", description=__doc__.split("\n\n")[0])
    fc.add_arguments(p, trials=1000, noise="both")
    add_diameter_arguments(p)
    args = parse_diameter_arguments(p, argv)
    data = sync(args)
    js, png = fc.write_outputs(args.out, "sync-diameter", data, plot(data))
    print(f"wrote {js} and {png}")
    return 0
