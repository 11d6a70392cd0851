"""``hil figure NAME``: the paper's §V figures, one module per figure (``tools/figure_*.py``).

Each entry maps a figure name to ``module:function`` taking the remaining argv; a figure writes ``OUT/NAME.png``
and ``OUT/NAME.json`` (docs/figures.md).
"""

from __future__ import annotations

import importlib

FIGURES: dict[str, tuple[str, str]] = {
    "misid-spread": ("tools.figure_misid:main_spread", "§V-B misidentification vs power disparity × delay spread"),
    "misid-diameter": ("tools.figure_misid:main_diameter", "§V-B misidentification vs network diameter"),
    "sync-diameter": ("tools.figure_sync:main", "§V-B synchronisation metric M[n0] vs network diameter"),
    "cdf": ("tools.figure_cdf:main", "§V-C CDF of the localisation error: proposed, physics, AoA, TDoA"),
}


def usage() -> str:
    lines = ["usage: hil figure NAME [options]", "", "figures:"]
    lines += [f"  {name:<15} {help_}" for name, (_, help_) in FIGURES.items()]
    lines += ["", "`hil figure NAME --help` describes each figure's options."]
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    name = argv[0]
    if name not in FIGURES:
        print(f"hil figure: unknown figure {name!r}\n\n{usage()}")
        return 2
    module, func = FIGURES[name][0].split(":")
    return int(getattr(importlib.import_module(module), func)(argv[1:]) or 0)
