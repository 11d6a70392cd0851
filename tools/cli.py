"""`hil` command line: one sub-command per module, imported only when used.

Each entry maps a sub-command to ``module:function``; the function takes the remaining argv (list of str)
and returns an exit code.
"""

from __future__ import annotations

import importlib
import sys

COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("tools.runner:main", "fly a scenario end to end (lockstep or real time)"),
    "inject": ("tools.cmd_inject:main", "start a fault in a running `hil run` (its control socket)"),
    "sitl": ("tools.cmd_sitl:main", "fly the SITL vehicle alone for any ground station"),
    "pluto-server": ("tools.cmd_pluto_server:main", "serve the virtual Pluto over libiio's iiod protocol"),
    "view": ("tools.view_playback:main_view", "play a finished run on the live page (slider, play, speed)"),
    "debrief": ("tools.view_playback:main_debrief", "one HTML file (and a PNG) of a finished run"),
    "replay": ("tools.replay:main", "re-run onboard processing on a recorded flight.mcap and compare"),
    "report": ("tools.report:main", "pictures and error CDF from run directories"),
    "bench": ("tools.bench:main", "benchmarks; each prints a JSON line"),
    "sweep": ("tools.sweep:main", "run a scenario over many seeds"),
    "figure": ("tools.figures:main", "the paper's §V figures (misid-spread, misid-diameter, sync-diameter, cdf)"),
    "demo": ("tools.demo:main", "the signal chain on a synthetic 6-UE scene"),
}


def usage() -> str:
    lines = ["usage: hil COMMAND [options]", "", "commands:"]
    lines += [f"  {name:<13} {help_}" for name, (_, help_) in COMMANDS.items()]
    lines.append("")
    lines.append("`hil COMMAND --help` describes each command.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"hil: unknown command {name!r}\n\n{usage()}", file=sys.stderr)
        return 2
    target = COMMANDS[name][0]
    module_name, func_name = target.split(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name == module_name:
            print(f"hil: command {name!r} is not available yet ({module_name} missing)", file=sys.stderr)
            return 2
        raise
    return int(getattr(module, func_name)(rest) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
