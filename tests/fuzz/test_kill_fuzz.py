"""Issue #16 part 7: kill -9 of a lockstep ``hil run ci_smoke`` at seeded random sim times, then both logs read.

Reuses tests/tools/test_crashlogs.py: the run kills itself with SIGKILL at the first capture at or after the drawn
sim time (``KILL_AT``, so the bound is exact), and ``_check_prefix`` asserts that what the hil recovery path reads
of world.mcap and flight.mcap is a prefix of the complete run's messages (the session's ``ci_smoke_reference``)
reaching to within ~1 s of the sim time the run had reached; the plain ``mcap`` reader reads the same count. The
figures go to stdout as one JSON line ``fuzz-kill: {...}``.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from onboard.mcap_file import scan
from tests.tools.test_crashlogs import ENV, KILL_AT, ROOT, _check_prefix, _plain

SEED = 16_107
N_KILLS = 2
KILL_WINDOW_S = (4.0, 40.0)  # the kill's sim time is drawn uniformly in this window (ci_smoke flies ~100 s)


@pytest.mark.slow
def test_kill_9_at_seeded_random_points(tmp_path, ci_smoke_reference):
    rng = np.random.default_rng(SEED)
    t_kills = sorted(float(round(t, 2)) for t in rng.uniform(*KILL_WINDOW_S, N_KILLS))
    figures = {"seed": SEED, "kills": 0, "crashes": 0, "runs": []}
    t0 = time.monotonic()
    procs = []
    for i, t_kill in enumerate(t_kills):  # both at once: the machine's two cores
        out = tmp_path / f"kill{i}"
        procs.append((t_kill, out, subprocess.Popen(
            [sys.executable, "-c", KILL_AT, str(t_kill), "run", "ci_smoke", "--out", str(out), "--quiet"],
            cwd=ROOT, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)))
    for t_kill, out, p in procs:
        _, err = p.communicate(timeout=300)
        if p.returncode != -signal.SIGKILL:
            figures["crashes"] += 1
        assert p.returncode == -signal.SIGKILL, err[-2000:]
        figures["kills"] += 1
        t_reached = float(err.split("KILL t=")[1].split()[0])
        got = _check_prefix(out, ci_smoke_reference, t_reached)
        run = {"t_kill": t_kill, "t_reached": round(t_reached, 3)}
        for name, (n, full, last) in got.items():
            assert scan(out / name).footer and _plain(out / name) == n  # the user's reader reads all of it too
            run[name] = {"recovered": n, "complete_run": full, "up_to_t": round(last, 3)}
        figures["runs"].append(run)
    figures["wall_s"] = round(time.monotonic() - t0, 1)
    print("fuzz-kill: " + json.dumps(figures, sort_keys=True))
