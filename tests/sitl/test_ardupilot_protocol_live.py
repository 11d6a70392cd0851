"""SIM_JSON corner cases against a real arducopter: a restart resets the physics, 32-channel packets,
``no_time_sync``. Needs ``ARDUCOPTER=/path/to/arducopter``; skipped otherwise."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from sitl.ardupilot import DEFAULTS_FILE
from sitl.ardupilot.launcher import (
    ARDUCOPTER_ENV,
    ArduCopterOptions,
    ArduCopterProcess,
    ArduPilotSitl,
    find_arducopter,
    free_instance,
)
from sitl.json_bridge import FlightModelPhysics, JsonBridgeServer

pytestmark = [
    pytest.mark.arducopter,
    pytest.mark.slow,
    pytest.mark.skipif(not os.environ.get(ARDUCOPTER_ENV),
                       reason=f"no arducopter SITL binary: set {ARDUCOPTER_ENV}=/path/to/arducopter to run these"),
]

GROUND = (52.2297, 21.0122, 110.0)


def _options(tmp_path, instance: int, *extra_parms: str) -> ArduCopterOptions:
    defaults = [DEFAULTS_FILE]
    if extra_parms:
        extra = tmp_path / "extra.parm"
        extra.write_text("\n".join(extra_parms) + "\n")
        defaults.append(extra)
    physics_home = FlightModelPhysics.create(GROUND).home
    return ArduCopterOptions(binary=find_arducopter(), home=(*physics_home, 0.0), instance=free_instance(instance),
                             speedup=100, defaults=tuple(defaults), workdir=tmp_path / "w")


def test_a_restarted_arducopter_resets_the_physics(tmp_path):
    steps = []
    sitl = ArduPilotSitl(_options(tmp_path, 43), FlightModelPhysics.create(GROUND, np.random.default_rng(1)),
                         on_step=lambda rec: steps.append((rec.timestamp, rec.frame_count)))
    with sitl:
        sitl.advance_to(3.0)
        first_run = sitl.bridge.stats.steps
        assert sitl.bridge.stats.resets == 0 and steps[-1][1] == first_run - 1
        sitl.process.stop()  # arducopter goes away; the same bridge serves its successor
        second = ArduCopterProcess(sitl.process.options)
        second.start()
        try:
            server = JsonBridgeServer(sitl.bridge, sock=second.json_socket)
            deadline = time.monotonic() + 60
            while sitl.bridge.stats.steps < first_run + 1200 and time.monotonic() < deadline:
                server.poll(timeout=0.1)
        finally:
            second.stop()
    assert sitl.bridge.stats.resets == 1  # its frame_count started again from 0
    restart = next(i for i in range(1, len(steps)) if steps[i][1] < steps[i - 1][1])
    assert steps[restart][0] == pytest.approx(1 / 1200, abs=1e-12)  # physics time started again too
    assert steps[restart - 1][0] == pytest.approx(3.0, abs=1 / 1200 + 1e-9)
    assert sitl.bridge.stats.garbage == 0


def test_32_channel_servo_packets_from_servo_32_enable(tmp_path):
    sitl = ArduPilotSitl(_options(tmp_path, 44, "SERVO_32_ENABLE 1"),
                         FlightModelPhysics.create(GROUND, np.random.default_rng(1)))
    with sitl:
        sitl.advance_to(2.0)
        assert sitl.bridge.stats.channels == 32 and sitl.bridge.stats.garbage == 0
        assert sitl.bridge.stats.steps == 2400


def test_no_time_sync_is_accepted(tmp_path):
    sitl = ArduPilotSitl(_options(tmp_path, 45), FlightModelPhysics.create(GROUND, np.random.default_rng(1)),
                         no_time_sync=True)
    with sitl:
        sitl.advance_to(2.0)
        assert sitl.bridge.stats.steps == 2400 and sitl.bridge.stats.frame_rate == 1200
    assert "no_time_sync" in (sitl.process.workdir / "arducopter.log").read_text()


def test_lockstep_without_commands_is_bit_for_bit_repeatable(tmp_path):
    """With no MAVLink input, arducopter under the synthetic clock is deterministic: same servo outputs, same
    trajectory, step for step (commands from a client land on frames that depend on scheduling)."""
    import hashlib

    def run(k: int) -> tuple[str, int]:
        digest, count = hashlib.sha256(), [0]

        def on_step(rec) -> None:
            digest.update(repr((rec.frame_count, rec.pwm, rec.state.position, rec.state.quaternion)).encode())
            count[0] += 1

        options = _options(tmp_path / str(k), 46)
        with ArduPilotSitl(options, FlightModelPhysics.create(GROUND, np.random.default_rng(7)), on_step=on_step) as s:
            s.advance_to(10.0)
        return digest.hexdigest(), count[0]

    first, second = run(0), run(1)
    assert first == second and first[1] == 12000
