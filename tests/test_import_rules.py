"""The design's one hard rule, as a check of the import graph (docs/architecture.md, "Import rules").

- onboard never imports sitl, rf_emulator or the harness (tools);
- rf_emulator imports nothing of onboard but onboard.nr;
- sitl and rf_emulator do not import each other; sitl imports nothing of onboard.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ["onboard", "sitl", "rf_emulator", "tools"]


def imported_modules(path: Path) -> list[tuple[int, str]]:
    """Absolute module names imported by a file, relative imports resolved against its package."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            found.append((node.lineno, mod))
            # `from onboard import dsp` imports onboard.dsp
            found += [(node.lineno, f"{mod}.{alias.name}") for alias in node.names]
    return found


def violation(source_pkg: str, module: str) -> str | None:
    top = module.split(".")[0]
    if source_pkg == "onboard" and top in ("sitl", "rf_emulator", "tools", "hil"):
        return "onboard must not import the harness"
    if source_pkg == "rf_emulator":
        if top == "sitl":
            return "rf_emulator and sitl must not import each other"
        if top == "tools":
            return "rf_emulator must not import the harness"
        if top == "onboard" and module not in ("onboard", "onboard.nr") and not module.startswith("onboard.nr."):
            return "rf_emulator may import only onboard.nr of onboard"
    if source_pkg == "sitl" and top in ("rf_emulator", "onboard", "tools"):
        return f"sitl must not import {top}"
    return None


def find_violations(root: Path = ROOT) -> list[str]:
    out = []
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            seen = set()
            for lineno, module in imported_modules(path):
                why = violation(pkg, module)
                if why and lineno not in seen:
                    seen.add(lineno)
                    out.append(f"{path.relative_to(root)}:{lineno}: imports {module}: {why}")
    return out


def test_import_rules_hold():
    assert find_violations() == []


@pytest.mark.parametrize(
    "pkg,module,bad",
    [
        ("onboard", "rf_emulator.pluto", True),
        ("onboard", "tools.runner", True),
        ("onboard", "sitl", True),
        ("onboard", "onboard.nr.srs", False),
        ("rf_emulator", "onboard.nr", False),
        ("rf_emulator", "onboard.nr.srs", False),
        ("rf_emulator", "onboard.dsp.sync", True),
        ("rf_emulator", "onboard.nrx", True),
        ("rf_emulator", "sitl.autopilot", True),
        ("sitl", "rf_emulator.channel", True),
        ("tools", "onboard.flight", False),
    ],
)
def test_rule_catches(pkg, module, bad):
    assert (violation(pkg, module) is not None) == bad


def test_checker_sees_relative_and_from_imports(tmp_path):
    (tmp_path / "onboard").mkdir()
    (tmp_path / "onboard" / "x.py").write_text("from rf_emulator import pluto\nimport tools.cli\n")
    (tmp_path / "rf_emulator").mkdir()
    (tmp_path / "rf_emulator" / "y.py").write_text("from onboard import dsp\nfrom onboard.nr import srs\n")
    for pkg in ("sitl", "tools"):
        (tmp_path / pkg).mkdir()
    global ROOT
    saved, ROOT = ROOT, tmp_path
    try:
        found = find_violations(tmp_path)
    finally:
        ROOT = saved
    assert len(found) == 3, found
