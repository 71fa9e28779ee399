"""The signing lockout (a frame changes signing state only after its signature verifies),
replays, and the reply address (only a peer that sent a valid frame gets telemetry)."""

import socket
import time

from apsim_helpers import Link
from pymavlink.dialects.v20 import common as M

from autopilot_sim import AutopilotSim, SimConfig, Vehicle
from autopilot_sim.signing import BAD, OK, REPLAYED, UNSIGNED, Signing

KEY = bytes(range(32))
CLIENT = (245, 190)  # apsim_helpers.Link's sysid / compid; its link id is 0


def poison_heartbeat(sysid=CLIENT[0], compid=CLIENT[1], link_id=0, timestamp=2**48 - 2):
    """The lockout frame: a HEARTBEAT that claims the client's signing stream (link id, system,
    component) with timestamp 2^48 - 2, carrying no valid signature (here: zeros)."""
    enc = M.MAVLink(None, sysid, compid)
    enc.signing.secret_key = bytes(32)  # any key: the signature is overwritten below
    enc.signing.sign_outgoing = True
    enc.signing.link_id = link_id
    enc.signing.timestamp = timestamp
    frame = bytearray(enc.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(enc))
    assert frame[2] & M.MAVLINK_IFLAG_SIGNED and frame[-13] == link_id
    assert int.from_bytes(frame[-12:-6], "little") == timestamp
    frame[-6:] = bytes(6)
    return bytes(frame)


def test_poison_heartbeat_does_not_lock_out_the_signed_client():
    v = Vehicle(0, signing_key=KEY)
    link = Link(v, key=KEY)
    assert link.command(400, 1).result == M.MAV_RESULT_ACCEPTED  # the genuine client works
    assert link.command(400, 0).result == M.MAV_RESULT_ACCEPTED
    link.send_raw(poison_heartbeat())
    assert v.counters.bad_signature == 1
    for _ in range(3):  # genuine signed commands still get ACKs
        ack = link.command(400, 1)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, v.counters.as_dict()
        assert link.command(400, 0).result == M.MAV_RESULT_ACCEPTED
    assert v.counters.signature_replays == 0 and v.counters.commands_accepted >= 8


def test_unsigned_and_badly_signed_frames_never_touch_signing_state():
    enc = M.MAVLink(None, 1, 1)
    s = Signing(KEY, 0.0, enc)
    assert s.check(poison_heartbeat()) == BAD and s.streams == {}
    plain = M.MAVLink(None, *CLIENT)
    hb = plain.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(plain)
    assert s.check(hb) == UNSIGNED and s.streams == {}
    good = M.MAVLink(None, *CLIENT)
    good.signing.secret_key, good.signing.sign_outgoing, good.signing.timestamp = KEY, True, 1000
    f1 = good.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(good)
    assert s.check(f1) == OK and s.streams == {(0, CLIENT[0], CLIENT[1]): 1000}
    assert s.check(f1) == REPLAYED  # the same timestamp again
    assert s.check(poison_heartbeat()) == BAD and s.streams == {(0, CLIENT[0], CLIENT[1]): 1000}


def test_unsigned_heartbeat_is_rejected_while_signing_is_on():
    v = Vehicle(0, signing_key=KEY)
    Link(v)  # no key: an unsigned client
    plain = M.MAVLink(None, *CLIENT)
    v.receive_bytes(plain.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(plain), 0.0)
    assert v.counters.unsigned_rejected == 1 and not v.heard_client


def test_replayed_signed_command_is_not_acted_on_again():
    v = Vehicle(0, signing_key=KEY)
    link = Link(v, key=KEY)
    frame = link.frame(link.enc.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    link.send_raw(frame)
    assert v.armed
    link.command(400, 0)
    assert not v.armed
    link.send_raw(frame)  # a recorded arm command, replayed
    assert not v.armed and v.counters.signature_replays == 1


def _udp(port=0):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.settimeout(0.2)
    return s


def _heard(sock, seconds):
    end = time.time() + seconds
    while time.time() < end:
        try:
            if sock.recv(65535):
                return True
        except TimeoutError:
            pass
    return False


def test_garbage_sender_gets_nothing_a_valid_sender_gets_telemetry(port_base):
    listen, remote = port_base
    with AutopilotSim(SimConfig(count=1, listen_base_port=listen, remote_base_port=remote)) as sim:
        garbage, valid = _udp(), _udp()
        for _ in range(5):
            garbage.sendto(b"\xfd\x09garbage, not a frame", ("127.0.0.1", listen))
        assert not _heard(garbage, 1.5), "the sim streamed telemetry to a source of garbage"
        enc = M.MAVLink(None, *CLIENT)
        valid.sendto(
            enc.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(enc), ("127.0.0.1", listen)
        )
        assert _heard(valid, 2.0)
        garbage.sendto(b"more garbage", ("127.0.0.1", listen))  # garbage after a valid peer steals nothing
        assert not _heard(garbage, 1.0) and _heard(valid, 0.5)
        assert sim.counters(0)["bad_prefix"] + sim.counters(0)["truncated"] >= 6
        garbage.close()
        valid.close()


def test_wrongly_signed_sender_gets_nothing(port_base):
    listen, remote = port_base
    with AutopilotSim(SimConfig(count=1, listen_base_port=listen, remote_base_port=remote, signing_key=KEY)):
        bad = _udp()
        enc = M.MAVLink(None, *CLIENT)
        enc.signing.secret_key, enc.signing.sign_outgoing, enc.signing.timestamp = b"\x01" * 32, True, 1
        for _ in range(3):
            bad.sendto(
                enc.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(enc),
                ("127.0.0.1", listen),
            )
        bad.sendto(poison_heartbeat(), ("127.0.0.1", listen))
        assert not _heard(bad, 1.5)
        bad.close()
