"""Running a real ArduPilot ``arducopter`` SITL binary against the JSBSim F450 (see ``docs/ardupilot.md``).

``f450_quadx.parm`` is the defaults file handed to arducopter; :mod:`sitl.ardupilot.launcher` starts it in a
scratch directory, on loopback only, with the physics served by :mod:`sitl.json_bridge`.
"""

from pathlib import Path

DEFAULTS_FILE = Path(__file__).with_name("f450_quadx.parm")
"""The ArduCopter defaults file for the quad-X F450 (FRAME_CLASS 1, FRAME_TYPE 1)."""
