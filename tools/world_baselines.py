"""The baselines' wideband array in the world (docs/baselines.md): built from the scenario, fed at every capture.

When the scenario's mission has ``[baselines] methods``, the world holds a :class:`WorldArray`: the
``rf_emulator.wideband.WidebandArrayReceiver`` over the run's own ``RfScene`` (same UEs, scatterers, fields) with
the mission's array geometry (``[baselines.aoa]``) and the scenario's calibration errors (``[radio.array]``), and
the ``lawnhil-array`` IIO device's queue (``rf_emulator.array_device``). At each narrowband capture it synthesises
the first SRS occasion at or after the capture's start at the UAV's true pose and queues it.

Random streams are the baselines' own, keyed by the seed (not spawned from the run's generator, so the narrowband
world is the same bytes with and without them): calibration errors from ``default_rng([seed, 15]).spawn(2)[0]``,
each occasion's receiver noise from ``default_rng([seed, 15, 1, slot])`` — so ``hil figure cdf``'s post-hoc
synthesis of the same slot at the same pose gives the same samples.
"""

from __future__ import annotations

from typing import Any

import numpy as np

BASELINE_SEED_KEY = 15


def baselines_of(scenario) -> Any:
    """The mission's ``BaselinesConfig`` (``[mission.baselines]``), or None when it names no method."""
    from onboard.mission_config import MissionConfig

    cfg = MissionConfig.from_dict(scenario.mission_dict(), source=f"{scenario.source} [mission]").baselines
    return cfg if cfg.methods else None


def noise_rng(seed: int, slot_k: int) -> np.random.Generator:
    """The receiver noise of the wideband occasion in absolute slot ``slot_k``."""
    return np.random.default_rng([int(seed), BASELINE_SEED_KEY, 1, int(slot_k)])


def build_receiver(scenario, scene, *, geometry: str = "uca", elements: int = 6, spacing_m: float = 0.0625,
                   phase_error_deg: float | None = None, gain_error_db: float | None = None,
                   power_offset_db: float | None = None):  # fmt: skip
    """The world's ``WidebandArrayReceiver``: the array built with its calibration errors (the scenario's
    ``[radio.array]`` unless given), the receiver window on the gNB grid plus the offset it acquired (the UEs' mean
    relative arrival at 25 m above home, as the narrowband receiver's first acquisition)."""
    from rf_emulator.array import UavArray
    from rf_emulator.channel import C
    from rf_emulator.wideband import WidebandArrayReceiver, WidebandSettings

    spec = scenario.radio.array
    phase = spec.phase_error_deg if phase_error_deg is None else phase_error_deg
    gain = spec.gain_error_db if gain_error_db is None else gain_error_db
    power = spec.power_offset_db if power_offset_db is None else power_offset_db
    r_arr, _ = np.random.default_rng([int(scenario.seed), BASELINE_SEED_KEY]).spawn(2)
    array = UavArray.build(geometry, elements, spacing_m, phase, gain, r_arr)
    home = np.array(scenario.uav.home, float)
    d0 = [(np.linalg.norm(home + [0, 0, 25.0] - st.ue.position(0.0)) - np.linalg.norm(scene.gnb - st.ue.position(0.0)))
          / C for st in scene._states]  # fmt: skip
    return WidebandArrayReceiver(scene, array, WidebandSettings(rx_offset_s=float(np.mean(d0)),
                                                                power_offset_db=power))  # fmt: skip


def pose_near(timeline, t: float, t_end: float):
    """The UAV's true pose at ``t``: interpolated up to ``t_end`` (the world's present), extrapolated with the
    velocity beyond it."""
    from dataclasses import replace

    tq = min(t, t_end)
    pose = timeline.pose(tq)
    if t > tq:
        pose = replace(pose, position_enu=pose.position_enu + pose.velocity_enu * (t - tq))
    return pose


class WorldArray:
    """The array of a run: receiver, device queue, and the per-capture synthesis (module docstring)."""

    def __init__(self, scenario, scene, config, realtime: bool = False):
        from rf_emulator.array_device import ArraySource

        a = config.aoa
        self.seed = int(scenario.seed)
        self.rx = build_receiver(scenario, scene, geometry=a.geometry, elements=a.elements, spacing_m=a.spacing_m)
        sym = next(iter(self.rx.configs.values())).start_symbol
        self.symbol = sym
        n = self.rx.cp_samples(sym) + self.rx.nfft
        lsb = float(np.sqrt(self.rx.noise_w / 2)) / 2.0  # thermal noise at 2 LSB rms per I/Q component
        self.source = ArraySource(a.elements, n, self.rx.settings.sample_rate, lsb, realtime=realtime)
        self.windows: list[tuple[int, float]] = []  # (slot, window start s) of every window synthesised

    def device(self):
        """The ``lawnhil-array`` IIO device over this array's queue."""
        from rf_emulator.array_device import array_device

        return array_device(self.source)

    def on_capture(self, cap, timeline, log=None) -> None:
        """Synthesise and queue the first SRS occasion at or after the capture's start; world.mcap
        ``/baselines/windows``: its slot, window start (s) and the true pose it was synthesised at."""
        k = self.rx.first_occasion(cap.t_start)
        t_win = self.rx.symbol_start_s(k, self.symbol) + self.rx.settings.rx_offset_s
        pose = pose_near(timeline, t_win + 0.5 * self.rx.nfft / self.rx.settings.sample_rate,
                         cap.t_start + cap.duration_s)  # fmt: skip
        y, _ = self.rx.occasion(k, pose, rng=noise_rng(self.seed, k))
        self.source.push(k, y)
        self.windows.append((k, t_win))
        if log is not None:
            p, v = pose.position_enu.tolist(), pose.velocity_enu.tolist()
            log.write("/baselines/windows", {
                "capture": cap.index, "slot": k, "t_window": float(t_win), "east": p[0], "north": p[1], "up": p[2],
                "v_east": v[0], "v_north": v[1], "v_up": v[2], "roll": float(pose.roll), "pitch": float(pose.pitch),
                "yaw": float(pose.yaw)}, cap.t_start)  # fmt: skip


def serving_context(world, uri: str):
    """The iiod context of a run: the Pluto's, plus the array device when the world has one."""
    from rf_emulator.iio_context import pluto_context

    ctx = pluto_context(world.pluto, uri=uri)
    if getattr(world, "array", None) is not None:
        ctx.devices.append(world.array.device())
    return ctx
