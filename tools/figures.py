"""``hil figure NAME …``: the paper's §V figures, one module per figure (``tools/figure_*.py``, docs/baselines.md)."""

from __future__ import annotations

import importlib
import sys

FIGURES: dict[str, tuple[str, str]] = {
    "cdf": ("tools.figure_cdf", "CDF of the localisation error, proposed vs physics vs AoA vs TDoA (§V-C)"),
}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in FIGURES:
        print("usage: hil figure NAME [options]\n\nfigures:")
        for name, (_, help_) in FIGURES.items():
            print(f"  {name:<8} {help_}")
        return 0 if not argv or argv[0] in ("-h", "--help") else 2
    return int(importlib.import_module(FIGURES[argv[0]][0]).main(argv[1:]) or 0)
