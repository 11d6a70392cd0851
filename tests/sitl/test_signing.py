"""MAVLink 2 signing of the SITL vehicle (sitl/mavlink_signing.py, ArduPilot 4.6 GCS_Signing.cpp) with real pymavlink
clients: signed clients command the vehicle, unsigned, badly signed and replayed messages are refused and counted."""

import numpy as np
import pytest

from sitl.mavlink_messages import EPOCH_UNIX_S
from sitl.mavlink_signing import (
    SIGNING_EPOCH_UNIX_S,
    SigningKeyError,
    load_signing_key,
    passphrase_to_key,
    signing_timestamp,
)
from sitl.sensors import SensorConfig
from sitl.vehicle import SitlVehicle

from .helpers import HOME, LockstepClient, mavutil

M = mavutil.mavlink
KEY = passphrase_to_key("field-team-2026")
OTHER = passphrase_to_key("someone-else")


def radio_only(_mav, msg_id):
    return msg_id in (M.MAVLINK_MSG_ID_RADIO_STATUS, M.MAVLINK_MSG_ID_RADIO)


@pytest.fixture
def vehicle():
    v = SitlVehicle(HOME, np.random.default_rng(7), tcp_port=0, signing_key=KEY,
                    sensors=SensorConfig(fix_time_s=1.0, ekf_ready_s=3.0))
    yield v
    v.close()


def signed_client(vehicle, key=KEY, **kw):
    c = LockstepClient(vehicle, **kw)
    c.conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=radio_only)  # wall-clock timestamp
    return c


# ---------------------------------------------------------------------------------------------------------- key files
def test_key_file_hex_or_mavproxy_passphrase(tmp_path):
    from MAVProxy.modules.mavproxy_signing import SigningModule

    f = tmp_path / "key"
    f.write_text("field-team-2026\n")
    assert load_signing_key(f) == KEY == SigningModule.passphrase_to_key(None, "field-team-2026")
    f.write_text(KEY.hex().upper() + "\n")
    assert load_signing_key(f) == KEY
    for text, why in (("", "empty"), ("two words", "one word"), ("pässword", "ASCII")):
        f.write_text(text)
        with pytest.raises(SigningKeyError, match=f"signing key {f}: .*{why}"):
            load_signing_key(f)
    with pytest.raises(SigningKeyError, match="missing.*cannot read"):
        load_signing_key(tmp_path / "missing")


# ------------------------------------------------------------------------------------------------- signed vehicle
def test_signed_client_arms_and_sets_params_and_the_vehicle_signs(vehicle):
    c = signed_client(vehicle)
    try:
        c.run(4.0)
        heard = [m for m in c.log if m.get_type() == "HEARTBEAT"]
        assert heard and all(m._signed for m in heard)  # verified with the key by the client's parser
        c.mav.param_set_send(1, 1, b"WPNAV_SPEED", 350.0, M.MAV_PARAM_TYPE_REAL32)
        assert c.wait_type("PARAM_VALUE", cond=lambda m: m.param_id == "WPNAV_SPEED").param_value == 350.0
        assert vehicle.params["WPNAV_SPEED"] == 350.0
        assert c.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4).result == 0
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
        assert vehicle.autopilot.armed
        st = vehicle.endpoint.signing.stats
        assert st["signed_in"] >= 5 and st["unsigned_refused"] == st["bad_signature"] == st["old_timestamp"] == 0
    finally:
        c.close()


def test_unsigned_client_is_ignored_but_radio_status_is_taken(vehicle):
    c = LockstepClient(vehicle)
    try:
        c.run(4.0)
        c.mav.param_set_send(1, 1, b"ARMING_CHECK", 0, M.MAV_PARAM_TYPE_INT32)
        c.mav.param_set_send(1, 1, b"MAV_SYSID", 7, M.MAV_PARAM_TYPE_INT32)
        c.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        c.mav.radio_status_send(200, 190, 100, 20, 18, 0, 0)
        msgs = c.run(1.0)
        assert not any(m.get_type() in ("PARAM_VALUE", "COMMAND_ACK") for m in msgs)
        assert not vehicle.autopilot.armed
        assert vehicle.params["ARMING_CHECK"] == 1 and vehicle.endpoint.sysid == 1
        st = vehicle.endpoint.signing.stats
        assert st["unsigned_refused"] >= 3 + 4  # the three requests and the client's heartbeats
        assert st["unsigned_accepted"] == 1  # RADIO_STATUS, as ArduPilot's accept_list
        assert vehicle.endpoint.stats["refused"] == st["unsigned_refused"]
        # the client cannot even read the vehicle without the key: a signed HEARTBEAT parses, unverified
        assert all(not m._signed for m in c.log)
    finally:
        c.close()


def test_bad_signature_and_replayed_messages_are_refused(vehicle):
    c = signed_client(vehicle)
    bad = signed_client(vehicle, key=OTHER, source_system=254)
    sent = []
    try:
        c.run(4.0)
        bad.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert bad.wait_type("COMMAND_ACK", 1.0) is None
        st = vehicle.endpoint.signing.stats
        assert st["bad_signature"] >= 1 and not vehicle.autopilot.armed
        # a captured signed PARAM_SET sent again (same link, then another): its timestamp is not newer
        orig = c.mav.send
        c.mav.send = lambda m, force_mavlink1=False: (orig(m, force_mavlink1), sent.append(bytes(m.get_msgbuf())))
        c.mav.param_set_send(1, 1, b"WPNAV_SPEED", 350.0, M.MAV_PARAM_TYPE_REAL32)
        assert c.wait_type("PARAM_VALUE", cond=lambda m: m.param_id == "WPNAV_SPEED") is not None
        c.mav.send = orig
        c.mav.param_set_send(1, 1, b"WPNAV_SPEED", 500.0, M.MAV_PARAM_TYPE_REAL32)
        c.run(0.3)
        assert vehicle.params["WPNAV_SPEED"] == 500.0
        c.conn.write(sent[0])
        bad.conn.write(sent[0])  # the vehicle's links share their streams' timestamps, as ArduPilot's
        c.run(0.5)
        assert vehicle.params["WPNAV_SPEED"] == 500.0
        assert st["old_timestamp"] == 2
        # an old timestamp on a fresh stream: more than a minute behind the vehicle's clock
        c.conn.mav.signing.link_id = 9
        c.conn.mav.signing.timestamp = signing_timestamp(EPOCH_UNIX_S) - 61 * 100_000
        c.mav.param_set_send(1, 1, b"WPNAV_SPEED", 600.0, M.MAV_PARAM_TYPE_REAL32)
        c.run(0.5)
        assert vehicle.params["WPNAV_SPEED"] == 500.0 and st["old_timestamp"] == 3
    finally:
        c.close()
        bad.close()


def test_a_forged_future_timestamp_does_not_lock_a_stream_out(vehicle):
    """pymavlink stores a stream's timestamp before it checks the signature; the vehicle, like ArduPilot's C
    parser, keeps a stream's timestamp only from a message whose signature is right."""
    c = signed_client(vehicle)
    try:
        c.run(2.0)
        s = c.conn.mav.signing
        forged = c.mav.param_set_encode(1, 1, b"WPNAV_SPEED", 100.0, M.MAV_PARAM_TYPE_REAL32)
        keep = s.secret_key, s.timestamp
        s.secret_key, s.timestamp = OTHER, s.timestamp + 10**12  # same (link id, sysid, compid), years ahead
        c.conn.write(forged.pack(c.mav))
        s.secret_key, s.timestamp = keep
        c.run(0.3)
        c.mav.param_set_send(1, 1, b"WPNAV_SPEED", 350.0, M.MAV_PARAM_TYPE_REAL32)
        c.run(0.5)
        assert vehicle.params["WPNAV_SPEED"] == 350.0
        assert vehicle.endpoint.signing.stats["bad_signature"] == 1
    finally:
        c.close()


def test_setup_signing_changes_the_key_on_every_link_but_not_when_armed(vehicle):
    c = signed_client(vehicle)
    other_link = signed_client(vehicle, source_system=253)
    try:
        c.run(4.0)
        new = passphrase_to_key("rotated")
        c.mav.setup_signing_send(1, 1, list(new), signing_timestamp(EPOCH_UNIX_S + 4))
        c.run(0.3)
        assert vehicle.endpoint.signing.key == new
        c.mav.param_set_send(1, 1, b"WPNAV_SPEED", 350.0, M.MAV_PARAM_TYPE_REAL32)  # still the old key
        c.run(0.5)
        assert vehicle.params["WPNAV_SPEED"] != 350.0
        for cl in (c, other_link):
            cl.conn.setup_signing(new, sign_outgoing=True, allow_unsigned_callback=radio_only)
        other_link.mav.param_set_send(1, 1, b"WPNAV_SPEED", 350.0, M.MAV_PARAM_TYPE_REAL32)
        assert other_link.wait_type("PARAM_VALUE", cond=lambda m: m.param_id == "WPNAV_SPEED").param_value == 350
        assert c.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4).result == 0
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
        c.mav.setup_signing_send(1, 1, [0] * 32, 0)  # would turn signing off: refused while armed
        t = c.wait_type("STATUSTEXT", 1.0, lambda m: "signing" in m.text)
        assert t.text == "ERROR: Won't setup signing when armed" and vehicle.endpoint.signing.key == new
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196).result == 0
        c.mav.setup_signing_send(1, 1, [0] * 32, 0)  # disarmed: all zero turns signing off (ArduPilot)
        c.run(0.3)
        assert not vehicle.endpoint.signing.enabled
        plain = LockstepClient(vehicle, source_system=252)
        plain.mav.param_set_send(1, 1, b"WPNAV_SPEED", 420.0, M.MAV_PARAM_TYPE_REAL32)
        assert plain.wait_type("PARAM_VALUE", cond=lambda m: m.param_id == "WPNAV_SPEED").param_value == 420
        plain.close()
    finally:
        c.close()
        other_link.close()


def test_unsigned_setup_signing_is_refused_once_a_key_is_set_and_taken_before():
    v = SitlVehicle(HOME, np.random.default_rng(7), tcp_port=0)
    c = LockstepClient(v)
    try:
        c.run(1.0)
        c.mav.setup_signing_send(1, 1, list(KEY), signing_timestamp(EPOCH_UNIX_S))  # MAVProxy's 'signing setup'
        c.run(0.3)
        assert v.endpoint.signing.key == KEY
        c.mav.setup_signing_send(1, 1, list(OTHER), signing_timestamp(EPOCH_UNIX_S))  # now unsigned: refused
        c.run(0.3)
        assert v.endpoint.signing.key == KEY and v.endpoint.signing.stats["unsigned_refused"] >= 1
    finally:
        c.close()
        v.close()


def test_lockstep_signatures_come_from_sim_time_and_repeat_byte_for_byte():
    def fly():
        out = []
        v = SitlVehicle(HOME, np.random.default_rng(3), tcp_port=0, signing_key=KEY,
                        on_mavlink=lambda t, d, raw: out.append((t, d, raw)) if d == "out" else None)
        c = LockstepClient(v, source_system=1)
        c.conn.mav.srcComponent = 191
        c.conn.setup_signing(KEY, sign_outgoing=True, allow_unsigned_callback=radio_only, initial_timestamp=0,
                             link_id=0)  # as onboard/ does: it adopts the vehicle's timestamp
        c.mav.request_data_stream_send(1, 1, 0, 4, 1)  # timestamp 0, before it heard the vehicle: refused
        c.run(1.0)
        assert v.endpoint.signing.stats["old_timestamp"] >= 1 and v.endpoint.stats["in"] == 0
        c.mav.request_data_stream_send(1, 1, 0, 4, 1)
        c.run(3.0)
        assert v.endpoint.signing.stats["signed_in"] >= 3
        c.close()
        v.close()
        return out

    a, b = fly(), fly()
    assert a == b and len(a) > 20
    for t, _, raw in a:
        assert raw[2] & M.MAVLINK_IFLAG_SIGNED
        ts = int.from_bytes(raw[-12:-6], "little")
        # 10 µs ticks since 2015 at the scenario epoch + sim time (plus one tick per message sent)
        assert -1e-4 < ts / 1e5 + SIGNING_EPOCH_UNIX_S - (EPOCH_UNIX_S + t) < 0.05
