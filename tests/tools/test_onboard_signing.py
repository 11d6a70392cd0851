"""The onboard computer's MAVLink link signed with the vehicle's key ([mavlink] signing_key of mission.toml): its
Vehicle port gets telemetry and arms a signed SITL vehicle; with the wrong key it hears nothing and arms nothing."""

import numpy as np
import pytest

from onboard.mission_config import MissionConfig, MissionConfigError
from onboard.signing import key_from_text, refused
from onboard.vehicle import Vehicle
from sitl.mavlink_signing import key_from_text as sitl_key_from_text
from sitl.mavlink_signing import passphrase_to_key
from sitl.sensors import SensorConfig
from sitl.vehicle import SitlVehicle
from tests.onboard.test_flight_peer import mission_dict

HOME = (45.5232, 9.0410, 120.0)


def fly(tmp_path, vehicle_pass: str, onboard_pass: str, seconds: float = 8.0):
    (tmp_path / "key").write_text(onboard_pass + "\n")
    (tmp_path / "mission.toml").write_text("")  # relative key paths are relative to the mission file
    cfg = MissionConfig.from_dict(mission_dict(mavlink={"signing_key": "key"}), source=str(tmp_path / "mission.toml"))
    assert cfg.mavlink.signing_key == str(tmp_path / "key")
    v = SitlVehicle(HOME, np.random.default_rng(1), tcp_port=0, signing_key=passphrase_to_key(vehicle_pass),
                    sensors=SensorConfig(fix_time_s=1.0, ekf_ready_s=3.0))
    ov = Vehicle(f"tcp:127.0.0.1:{v.addresses['tcp'][1]}", cfg)
    arm = None
    try:
        t = 0.0
        while t < seconds:
            t += 0.1
            v.advance_to(t)
            ov.poll()
            ov.service(ov.time_s)
            if arm is None and ov.last_position_t is not None and t > 4.0:
                ov.set_mode("GUIDED", ov.time_s)
                arm = ov.arm(ov.time_s)
        return v, ov, arm
    finally:
        ov.conn.close()
        v.close()


def test_onboard_signs_with_the_vehicle_key_and_arms_it(tmp_path):
    v, ov, arm = fly(tmp_path, "field-team-2026", "field-team-2026")
    st = v.endpoint.signing.stats
    assert ov.last_position_t is not None and arm is not None and arm.status == "accepted"
    assert v.autopilot.armed
    assert st["signed_in"] > 10 and st["unsigned_refused"] == st["bad_signature"] == 0
    assert refused(ov.conn) == 0


def test_onboard_with_the_wrong_key_is_refused_both_ways(tmp_path):
    v, ov, arm = fly(tmp_path, "field-team-2026", "guess", seconds=5.0)
    assert ov.last_position_t is None and ov.target_system is None and arm is None and not v.autopilot.armed
    assert refused(ov.conn) >= 5  # the vehicle's heartbeats (1 Hz) and statustexts
    st = v.endpoint.signing.stats  # onboard's heartbeats, stamped from 0: refused already for their timestamp
    assert st["old_timestamp"] >= 1 and st["signed_in"] == 0


def test_onboard_and_sitl_read_key_files_alike(tmp_path):
    for text in ("field-team-2026", "ab" * 32, " spaced\n"):
        assert key_from_text(text) == sitl_key_from_text(text)
    (tmp_path / "mission.toml").write_text("")
    with pytest.raises(MissionConfigError, match=r"mission.toml: mavlink.signing_key: signing key .*nokey.*cannot"):
        MissionConfig.from_dict(mission_dict(mavlink={"signing_key": "nokey"}), source=str(tmp_path / "mission.toml"))
