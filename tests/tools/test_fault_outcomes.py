"""Expected outcomes of the faults a team rehearses (docs/faults.md, "Expected outcomes"): one test per row.

Each test flies ``ci_smoke`` (the CI mission) with ``hil run``'s own code, in lockstep, and injects the fault live,
the way ``hil inject`` does: through the run's control socket while the mission flies, at the first moment the
run's sim time is past ``at_s`` (lockstep runs ~15x faster than real time, so that is within a fraction of a sim
second). It then reads what the run left — summary.json (phase, reason, timeline), world.mcap (the autopilot's
STATUSTEXT, the truth) — and asserts the row's outcome: what ArduCopter does and what the mission does.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from pathlib import Path

import pytest

from tools import control, runner, worldlog
from tools import scenario as sc

pytestmark = pytest.mark.slow


@dataclasses.dataclass
class Outcome:
    summary: dict
    out: Path
    injected: dict
    texts: list[tuple[float, int, str]]  # (t, severity, text) the vehicle sent

    def text_after(self, prefix: str, t0: float) -> tuple[float, int, str] | None:
        return next((x for x in self.texts if x[0] >= t0 and x[2].startswith(prefix)), None)

    @property
    def fault_t(self) -> float:
        return float(self.injected["event"]["start_s"])

    def modes(self) -> list[tuple[float, str]]:
        """(t, mode) at each change of the vehicle's mode, from its HEARTBEATs in world.mcap."""
        from sitl.autopilot import MODE_NAMES

        out: list[tuple[float, str]] = []
        for _, _, m in worldlog.iter_topic(self.out / "world.mcap", "/mavlink/from_vehicle"):
            f = m.get("fields") or {}
            if m.get("type") == "HEARTBEAT" and f.get("type") == 2:  # MAV_TYPE_QUADROTOR: the autopilot's own
                mode = MODE_NAMES.get(f.get("custom_mode"))
                if not out or out[-1][1] != mode:
                    out.append((float(m["t"]), mode))
        return out


def fly_with_fault(tmp_path: Path, fault: str, at_s: float, duration_s: float | None = None,
                   scenario: str | sc.Scenario = "ci_smoke", **params) -> Outcome:
    s = sc.load(scenario) if isinstance(scenario, str) else scenario
    out = tmp_path / "run"
    result: dict = {}

    def fly():
        try:
            result["run"] = runner.run(s, out, progress=False, log_iq=False)
        except BaseException as exc:  # noqa: BLE001 - reported by the test thread
            result["error"] = exc

    th = threading.Thread(target=fly, name=f"fly-{fault}")
    th.start()
    injected = None
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and th.is_alive():
            try:
                st = control.request(out, {"cmd": "status"}, timeout=5)
            except (OSError, ValueError):
                time.sleep(0.02)
                continue
            if st.get("t_sim", 0.0) >= at_s:
                msg = {"fault": fault, **params}
                if duration_s is not None:
                    msg["duration_s"] = duration_s
                injected = control.request(out, msg, timeout=5)
                break
            time.sleep(0.01)
    finally:
        th.join(timeout=300)
    assert "error" not in result, result.get("error")
    assert injected is not None and injected.get("ok"), injected
    texts = []
    for _, _, m in worldlog.iter_topic(out / "world.mcap", "/mavlink/from_vehicle"):
        if m.get("type") == "STATUSTEXT":
            f = m["fields"]
            texts.append((float(m["t"]), int(f["severity"]), str(f["text"])))
    return Outcome(result["run"].summary, out, injected, texts)


def _timeline_has(o: Outcome, fault: str, *, ended: bool) -> None:
    kinds = [(e["kind"], e["source"]) for e in o.summary["timeline"] if e["name"] == fault]
    assert ("fault_start", "inject") in kinds, o.summary["timeline"]
    if ended:
        assert ("fault_end", "inject") in kinds, kinds


def _completes(o: Outcome) -> None:
    s = o.summary
    assert s["completed"] and s["phase"] == "DONE" and s["reason"] == "complete", (s["phase"], s["reason"], s["note"])
    assert s["n_found"] == s["n_ues"] and s["all_identified"], [(u["id"], u["found"]) for u in s["ues"]]


# --- faults the mission rides out -----------------------------------------------------------------------------


def test_gust_mission_completes(tmp_path):
    o = fly_with_fault(tmp_path, "wind", 40.0, 10.0, speed_ms=8.0, direction_deg=270.0, turbulence=1.0)
    _completes(o)
    _timeline_has(o, "wind", ended=True)


def test_weak_motor_mission_completes(tmp_path):
    o = fly_with_fault(tmp_path, "motor", 40.0, 15.0, motor=2, thrust=0.8)
    _completes(o)
    _timeline_has(o, "motor", ended=True)
    assert not any(t.startswith("Crash") for _, _, t in o.texts)


def test_silent_ue_mission_completes_and_still_finds_it(tmp_path):
    o = fly_with_fault(tmp_path, "ue_silent", 50.0, 20.0, ue="UE1")
    _completes(o)
    _timeline_has(o, "ue_silent", ended=True)


def test_sdr_overflow_burst_costs_buffers_only(tmp_path):
    o = fly_with_fault(tmp_path, "sdr_overflow", 50.0, buffers=5)
    _completes(o)
    caps = [m for _, _, m in worldlog.iter_topic(o.out / "world.mcap", "/captures")]
    lost = [(c["t_start"], c["lost_before"]) for c in caps if c["lost_before"]]
    assert len(lost) == 1 and lost[0][1] == 5 and lost[0][0] > o.fault_t, lost  # the Pluto drops them silently
    _timeline_has(o, "sdr_overflow", ended=False)


def test_usb_disconnect_onboard_reconnects_and_completes(tmp_path):
    o = fly_with_fault(tmp_path, "usb_disconnect", 50.0, 3.0)
    _completes(o)
    _timeline_has(o, "usb_disconnect", ended=True)


def test_gnss_glitch_mission_completes(tmp_path):
    o = fly_with_fault(tmp_path, "gnss_glitch", 50.0, 5.0, north_m=5.0)
    _completes(o)
    _timeline_has(o, "gnss_glitch", ended=True)


def test_onboard_link_down_mission_holds_then_completes(tmp_path):
    o = fly_with_fault(tmp_path, "onboard_link_down", 50.0, 5.0)
    _completes(o)
    _timeline_has(o, "onboard_link_down", ended=True)
    start = next(e for e in o.summary["timeline"] if e["name"] == "onboard_link_down")
    assert start["detail"].get("applied") is True, start


def test_gcs_link_down_without_gcs_failsafe_changes_nothing(tmp_path):
    """FS_GCS_ENABLE is 0 by default (ArduCopter 4.6): losing the ground station's link is no failsafe."""
    o = fly_with_fault(tmp_path, "gcs_link_down", 50.0, 10.0)
    _completes(o)
    assert not o.text_after("GCS Failsafe", o.fault_t)


# --- faults that end the search --------------------------------------------------------------------------------


def test_gnss_loss_ekf_failsafe_lands_and_the_search_ends(tmp_path):
    """No GNSS: the EKF's variance passes FS_EKF_THRESH, ArduCopter's EKF failsafe (FS_EKF_ACTION 1) lands; the
    mission sees a LAND it did not command and ends the search with what it has."""
    o = fly_with_fault(tmp_path, "gnss_loss", 60.0, 60.0)
    s = o.summary
    ekf = o.text_after("EKF variance", o.fault_t)
    assert ekf is not None, o.texts[-10:]
    modes = o.modes()
    assert any(m == "LAND" and t >= o.fault_t for t, m in modes), modes
    assert s["phase"] in ("DONE", "ABORTED") and "LAND" in s["reason"], (s["phase"], s["reason"])
    _timeline_has(o, "gnss_loss", ended=False)  # the run ended on the ground before the fault did


def test_low_battery_mission_returns_home(tmp_path):
    """The pack drops to 20 %: the mission's own battery_rtl_percent (docs/mission.md) sends it home; ArduCopter's
    battery failsafe is off by default (BATT_FS_LOW_ACT 0)."""
    s0 = sc.load("ci_smoke")
    o = fly_with_fault(tmp_path, "battery", 60.0, None, scenario=s0, voltage_v=14.6)
    s = o.summary
    assert s["phase"] == "DONE" and s["reason"] == "low battery", (s["phase"], s["reason"])
    assert any(m == "RTL" and t >= o.fault_t for t, m in o.modes())


def test_rc_failure_radio_failsafe_rtl_ends_the_search(tmp_path):
    o = fly_with_fault(tmp_path, "rc_fail", 60.0, None, mode=1)
    s = o.summary
    assert o.text_after("Radio Failsafe", o.fault_t) is not None, o.texts[-10:]
    assert any(m == "RTL" and t >= o.fault_t for t, m in o.modes())
    assert s["phase"] == "DONE" and "RTL" in s["reason"], (s["phase"], s["reason"])


def test_motor_failure_crash_disarms_and_the_mission_stops(tmp_path):
    o = fly_with_fault(tmp_path, "motor", 60.0, None, motor=1, thrust=0.0)
    s = o.summary
    crash = o.text_after("Crash: Disarming", o.fault_t)
    assert crash is not None and crash[1] == 0, o.texts[-10:]
    assert s["phase"] in ("DONE", "ABORTED") and not s["completed"] or s["reason"] != "complete", (
        s["phase"], s["reason"])
