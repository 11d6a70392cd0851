"""``hil figure misid-spread`` and ``hil figure misid-diameter``: the paper's §V-B misidentification figures.

misid-spread: U_b = 2 and 4 UEs on one 1.44 MHz SRS subband, P(misidentification) against the inter-UE delay spread
(x) for each power disparity (one curve each), the noise relative to the strongest UE (one path per UE; geometry in
:mod:`tools.linklevel`). misid-diameter: U_b = 1, 2, 4, 8 over growing areas, equal transmit power, the TR 38.901
channel. P(misidentification) is per measurement of the first accepted occasion (a UE reported under a cyclic shift
that another UE's signal occupies); 95 % Wilson intervals. The paper's figures are images without data; its text
gives the reference drawn: < 1 % to ~10 km for U_b = 2 and to ~1 km for U_b = 4 (§V-B).
"""

from __future__ import annotations

import argparse
from typing import Any

from tools import figure_common as fc
from tools.linklevel import LinkConfig

PAPER_DIAMETER = {
    "source": "sensing-uav-srs.tex §V-B (text; the figure has no data)",
    "claims": [
        {"u_b": 2, "p_misid_below": 0.01, "up_to_diameter_m": 10000.0,
         "text": "the misidentification probability remains below 1% even for large-scale scenarios (up to ~10 km)"},
        {"u_b": 4, "p_misid_below": 0.01, "up_to_diameter_m": 1000.0,
         "text": "reliable identification (below 1% misidentification probability) is maintained only for smaller "
                 "deployment areas (on the order of ~1 km)"},
        {"u_b": 8, "p_misid_below": None, "up_to_diameter_m": None,
         "text": "Larger values of U_b (e.g., U_b = 8) are suitable only for small-scale deployments"},
    ],
}
PAPER_SPREAD = {
    "source": "sensing-uav-srs.tex §V-B (text; the figure has no data)",
    "claims": [
        {"u_b": 2, "text": "When U_b = 2, identification remains highly reliable even for large delay spreads"},
        {"u_b": 4, "text": "For U_b = 4, the impact of delay spread becomes more pronounced"},
    ],
    "reference_line": 0.01,
}
COLOURS = {1: "tab:gray", 2: "tab:blue", 4: "tab:orange", 8: "tab:red"}


def _floats(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a comma list of numbers") from None


def _ints(text: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a comma list of integers") from None


def _check_ub(parser: argparse.ArgumentParser, u_bs: list[int]) -> None:
    bad = [u for u in u_bs if u not in (1, 2, 4, 8)]
    if bad:
        parser.error(f"--u-b: {bad} not in 1, 2, 4, 8 (UEs evenly spaced over the 8 cyclic shifts)")


def spread(args: argparse.Namespace) -> dict[str, Any]:
    """Run misid-spread; → the figure's data (also what the test recomputes)."""
    configs = [LinkConfig("spread", u, noise="relative", snr_db=args.snr_db, seed=args.seed) for u in args.u_b]
    points = [{"disparity_db": d, "spread_us": s} for d in args.disparities for s in args.spreads]
    res = fc.run_curves(configs, points, args)
    rows = [{"u_b": cfg.u_b, **pt, **fc.misid_summary(res[(ci, pi)])}
            for ci, cfg in enumerate(configs) for pi, pt in enumerate(points)]
    return {"figure": "misid-spread", "noise": f"relative: the strongest UE at {args.snr_db:g} dB subband SNR",
            "channel": "one path per UE; powers spanning the disparity, delays spanning the spread (uniform draws)",
            "bandwidth_hz": 1.44e6, "trials_per_point": args.trials, "seed": args.seed, "points": rows,
            "paper": PAPER_SPREAD}


def plot_spread(data: dict[str, Any]):
    plt = fc.pyplot()
    u_bs = sorted({r["u_b"] for r in data["points"]})
    fig, axes = plt.subplots(1, len(u_bs), figsize=(5.5 * len(u_bs), 4), squeeze=False)
    for ax, u in zip(axes[0], u_bs):
        rows = [r for r in data["points"] if r["u_b"] == u]
        for d in sorted({r["disparity_db"] for r in rows}):
            rs = sorted((r for r in rows if r["disparity_db"] == d), key=lambda r: r["spread_us"])
            x = [r["spread_us"] for r in rs]
            y = [r["p_misid"] for r in rs]
            err = [[max(0.0, r["p_misid"] - r["ci95"][0]) for r in rs], [r["ci95"][1] - r["p_misid"] for r in rs]]
            ax.errorbar(x, y, yerr=err, marker="o", ms=3, capsize=2, label=f"{d:g} dB disparity")
        ax.axhline(0.01, color="k", ls="--", lw=1, label="paper: 1 % reference")
        ax.set_title(f"U_b = {u}")
        ax.set_xlabel("delay spread (µs)")
        ax.set_ylabel("P(misidentification)")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"Misidentification vs delay spread and power disparity (1.44 MHz SRS; {data['noise']}; "
                 f"{data['trials_per_point']} trials/point)", fontsize=9)
    return fig


def diameter(args: argparse.Namespace) -> dict[str, Any]:
    """Run misid-diameter; → the figure's data."""
    configs = [LinkConfig("diameter", u, noise=n, snr_db=args.snr_db, model=args.model, seed=args.seed)
               for n in fc.noise_modes(args) for u in args.u_b]
    points = [{"diameter_m": d} for d in args.diameters]
    res = fc.run_curves(configs, points, args)
    rows = [{"u_b": cfg.u_b, "noise": cfg.noise, **pt, **fc.misid_summary(res[(ci, pi)])}
            for ci, cfg in enumerate(configs) for pi, pt in enumerate(points)]
    return {"figure": "misid-diameter", "noise": _noise_text(args), "channel": _channel_text(args.model),
            "bandwidth_hz": 1.44e6, "trials_per_point": args.trials, "seed": args.seed, "points": rows,
            "paper": PAPER_DIAMETER}


def _noise_text(args: argparse.Namespace) -> dict[str, str]:
    text = {"relative": f"the strongest UE at {args.snr_db:g} dB subband SNR whatever the diameter",
            "physical": "23 dBm UEs, k·T0·B·F with B = 1.44 MHz, F = 7 dB"}
    return {n: text[n] for n in fc.noise_modes(args)}


def _channel_text(model: str) -> str:
    return (f"TR 38.901 {model}: LOS probability, path loss, shadowing, single-bounce multipath; UEs uniform over the "
            "disc, equal power, TA toward a gNB at its centre, the UAV at a uniform point at 25 m")


def plot_diameter(data: dict[str, Any]):
    plt = fc.pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    styles = {"relative": "-", "physical": ":"}
    for u, n, rs in fc.diameter_series(data["points"]):
        rs = [r for r in rs if r["p_misid"] is not None and r["p_misid"] == r["p_misid"]]
        if not rs:
            continue
        x = [r["diameter_m"] / 1e3 for r in rs]
        err = [[max(0.0, r["p_misid"] - r["ci95"][0]) for r in rs], [r["ci95"][1] - r["p_misid"] for r in rs]]
        ax.errorbar(x, [r["p_misid"] for r in rs], yerr=err, ls=styles[n], marker="o", ms=3, capsize=2,
                    color=COLOURS[u], label=f"U_b = {u} ({n} noise)")
    for c in data["paper"]["claims"]:
        if c["up_to_diameter_m"]:
            ax.plot([0.1, c["up_to_diameter_m"] / 1e3], [c["p_misid_below"]] * 2, color=COLOURS[c["u_b"]], lw=4,
                    alpha=0.35, solid_capstyle="butt", label=f"paper: U_b = {c['u_b']} < 1 % to "
                                                              f"{c['up_to_diameter_m'] / 1e3:g} km")
    ax.set_xscale("log")
    ax.set_yscale("symlog", linthresh=1e-3)
    ax.set_ylim(0, 1)
    ax.set_xlabel("network diameter (km)")
    ax.set_ylabel("P(misidentification)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    ax.set_title(f"Misidentification vs network diameter (1.44 MHz SRS, {data['trials_per_point']} trials/point)",
                 fontsize=9)
    return fig


def _parser(name: str, trials: int, noise: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=f"hil figure {name}", description=__doc__.split("\n\n")[0])
    fc.add_arguments(p, trials=trials, noise=noise)
    return p


def main_spread(argv: list[str]) -> int:
    p = _parser("misid-spread", 1000, "relative")
    p.add_argument("--u-b", type=_ints, default=[2, 4], help="UEs per subband (default 2,4)")
    p.add_argument("--disparities", type=_floats, default=[0.0, 3.0, 6.0, 10.0, 20.0],
                   help="power disparities, dB (default 0,3,6,10,20)")
    p.add_argument("--spreads", type=_floats, default=[0.0, 0.5, 1.0, 2.0, 3.0, 5.0, 8.0],
                   help="delay spreads, µs (default 0,0.5,1,2,3,5,8)")
    args = p.parse_args(argv)
    fc.check_arguments(p, args)
    _check_ub(p, args.u_b)
    if args.noise != "relative":
        p.error("misid-spread sets the powers relative to the strongest UE: --noise relative only")
    if any(d < 0 for d in args.disparities) or any(s < 0 for s in args.spreads):
        p.error("--disparities and --spreads must be >= 0")
    data = spread(args)
    js, png = fc.write_outputs(args.out, "misid-spread", data, plot_spread(data))
    print(f"wrote {js} and {png}")
    return 0


def add_diameter_arguments(p: argparse.ArgumentParser) -> None:
    """The options of the figures over network diameter (misid-diameter, sync-diameter)."""
    p.add_argument("--u-b", type=_ints, default=[1, 2, 4, 8], help="UEs per subband (default 1,2,4,8)")
    p.add_argument("--diameters", type=_floats, default=list(fc.DIAMETERS_M), help="network diameters, m")
    p.add_argument("--model", choices=("RMa", "UMa", "UMi"), default="RMa", help="TR 38.901 scenario (default RMa)")


def parse_diameter_arguments(p: argparse.ArgumentParser, argv: list[str]) -> argparse.Namespace:
    """Parse and check the options of :func:`add_diameter_arguments` (and figure_common's)."""
    args = p.parse_args(argv)
    fc.check_arguments(p, args)
    _check_ub(p, args.u_b)
    if any(d <= 0 for d in args.diameters):
        p.error("--diameters must be > 0")
    return args


def main_diameter(argv: list[str]) -> int:
    p = _parser("misid-diameter", 1000, "relative")
    add_diameter_arguments(p)
    args = parse_diameter_arguments(p, argv)
    data = diameter(args)
    js, png = fc.write_outputs(args.out, "misid-diameter", data, plot_diameter(data))
    print(f"wrote {js} and {png}")
    return 0
