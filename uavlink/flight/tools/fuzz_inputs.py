"""The hostile inputs of ``uavlink fuzz``, as bytes (no sockets): malformed MAVLink frames for the
vehicles, and the mesh / radio datagrams built from genuine traffic (forged, replayed, relayed).

Every vehicle frame is checked against a scratch :class:`autopilot_sim.Vehicle` before it is
used: the same parser must drop it (counted in a rejection counter, nothing handled, nothing sent
back), so the fuzz knows exactly which counters each frame must move on the real vehicles.
"""

from __future__ import annotations

import json
import random
import struct
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as M

from autopilot_sim import Vehicle
from uavlink.flight.protocol.control import CONTROL_MAGIC, seal
from uavlink.flight.protocol.mesh import MAGIC, TAG_SIZE

REJECT_COUNTERS = (
    "bad_prefix",
    "bad_crc",
    "bad_length",
    "truncated",
    "bad_other",
    "unknown_msgid",
    "unsigned_rejected",
    "bad_signature",
    "signature_replays",
    "foreign_target",
    "own_sysid_echo",
)
"""Where a dropped frame may be counted (autopilot_sim.counters.Counters)."""
_ALLOWED = set(REJECT_COUNTERS) | {"rx_datagrams", "rx_bytes", "rx_messages"}

VEHICLE_KINDS = (
    "random bytes",
    "bit flip",
    "truncated",
    "bad length",
    "unknown msgid",
    "fragments",
    "foreign target",
    "own sysid echo",
)


RADIO_KINDS = {  # kind -> (what the radio must count it as, needs raw sockets)
    "radio: garbage from a stray socket": (("unknown_source",), False),
    "radio: garbage, spoofed agent source": (("rejected_decode",), True),
    "radio: forged tag, spoofed agent source": (("rejected_auth",), True),
    "radio: another agent's message, spoofed source": (("rejected_auth",), True),
    "radio: replayed genuine, spoofed source": (("rejected_replay", "rejected_stale"), True),
}
AGENT_KINDS = {  # kind -> (counters at the agent, needs raw sockets / capture)
    "agent: garbage ('{' non-JSON, random)": (("mesh.rejected_decode",), False),
    "agent: forged control, plain JSON": (("mesh.rejected_decode",), False),
    "agent: forged control, wrong key": (("control.rejected_auth",), False),
    "agent: forged mesh message (bad tag)": (("mesh.rejected_auth",), True),
    "agent: relayed agent-to-radio datagram": (("mesh.rejected_auth",), True),
    "agent: relayed radio delivery (other receiver)": (("mesh.rejected_auth",), True),
    "agent: replayed radio delivery": (("mesh.rejected_replay", "mesh.rejected_stale"), True),
    "agent: relayed control (other receiver)": (("control.rejected_auth",), True),
    "agent: replayed control": (("control.rejected_replay",), True),
}


@dataclass
class VehicleFrames:
    """Datagrams for vehicle i (index), each one malformed or not addressed to it, and what it must count."""

    datagrams: list = field(default_factory=list)  # (vehicle index, kind, bytes, {counter: n it moves})
    per_kind: dict = field(default_factory=dict)  # kind -> datagrams
    rejected_candidates: int = 0
    """Candidates the scratch vehicle would have handled (e.g. a bit flip that stayed valid): not sent."""


def _templates(enc: M.MAVLink, sysid: int) -> list[bytes]:
    return [
        enc.command_long_encode(sysid, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(enc),
        enc.command_long_encode(sysid, 1, 22, 0, *([float("nan")] * 7)).pack(enc),
        enc.set_position_target_local_ned_encode(0, sysid, 1, 1, 0x9C7, 0, 0, 0, 5, 0, -1, 0, 0, 0, 0, 0).pack(enc),
        enc.param_set_encode(sysid, 1, b"COM_OF_LOSS_T", 0.1, 9).pack(enc),
        enc.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(enc),
    ]


_TEMPLATES: dict[int, list[bytes]] = {}


def _tpl(sysid: int) -> list[bytes]:
    t = _TEMPLATES.get(sysid)
    if t is None:
        t = _TEMPLATES[sysid] = _templates(M.MAVLink(None, 245, 190), sysid)
    return t


def _candidate(rng: random.Random, kind: str, sysid: int, num_vehicles: int) -> bytes:
    tpl = _tpl(sysid)
    if kind == "random bytes":
        return rng.randbytes(rng.randint(1, 120))
    if kind == "bit flip":
        b = bytearray(rng.choice(tpl))
        b[rng.randrange(1, len(b))] ^= 1 << rng.randrange(8)
        return bytes(b)
    if kind == "truncated":
        t = rng.choice(tpl)
        return t[: rng.randrange(1, len(t))]
    if kind == "bad length":
        b = bytearray(rng.choice(tpl))
        b[1] = (b[1] + rng.randrange(1, 255)) & 0xFF
        return bytes(b)
    if kind == "unknown msgid":
        b = bytearray(rng.choice(tpl))
        b[7:10] = struct.pack("<I", 0xA00000 + rng.randrange(0x5FFFFF))[:3]
        return bytes(b)
    if kind == "fragments":
        return b"\xfd".join(rng.randbytes(rng.randint(0, 30)) for _ in range(rng.randint(2, 5)))
    if kind == "foreign target":
        other = rng.choice([s for s in range(1, 256) if s != sysid and s != 0])
        return rng.choice(_tpl(other)[:4])
    if kind == "own sysid echo":
        echo = M.MAVLink(None, sysid, 1)
        return echo.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 0, 3).pack(echo)
    raise ValueError(kind)


def vehicle_frames(n: int, num_vehicles: int, seed: int) -> VehicleFrames:
    """``n`` datagrams spread over the vehicles and the kinds, each verified to be dropped and counted."""
    rng = random.Random(seed)
    scratch = [Vehicle(i) for i in range(num_vehicles)]
    out = VehicleFrames()
    k = 0
    while len(out.datagrams) < n:
        i = k % num_vehicles
        kind = VEHICLE_KINDS[(k // num_vehicles) % len(VEHICLE_KINDS)]
        k += 1
        data = _candidate(rng, kind, 1 + i, num_vehicles)
        delta = _drop_delta(scratch[i], data)
        if delta is None:
            out.rejected_candidates += 1
            scratch[i] = Vehicle(i)  # it may have acted on the candidate: start clean
            continue
        out.datagrams.append((i, kind, data, delta))
        out.per_kind[kind] = out.per_kind.get(kind, 0) + 1
    return out


def _drop_delta(v: Vehicle, data: bytes) -> dict[str, int] | None:
    """The rejection counters ``data`` moves on a vehicle, or None when the vehicle would not simply drop
    it (it handled a message, answered, or counted nothing)."""
    before = v.counters.as_dict()
    valid = v.receive_bytes(data, 0.0)
    answered = v.take_output()
    after = v.counters.as_dict()
    delta = {c: after[c] - before[c] for c in after if after[c] != before[c]}
    if valid or answered or set(delta) - _ALLOWED:
        return None
    rej = {c: d for c, d in delta.items() if c in REJECT_COUNTERS}
    return rej if sum(rej.values()) >= 1 else None


# ---------------------------------------------------------------------- mesh and radio
def corrupt_tag(rng: random.Random, data: bytes) -> bytes:
    """A genuine message with its tag changed: a forgery that is valid in every other respect."""
    b = bytearray(data)
    b[len(b) - 1 - rng.randrange(TAG_SIZE)] ^= 1 << rng.randrange(8)
    return bytes(b)


def garbage(rng: random.Random) -> bytes:
    """Bytes that are neither a mesh nor a control message (including the issue's ``{`` non-JSON)."""
    while True:
        choice = rng.randrange(4)
        if choice == 0:
            d = b"{" + rng.randbytes(rng.randint(0, 60))
        elif choice == 1:
            d = b'{"type": "kill"' + rng.randbytes(rng.randint(0, 8))
        elif choice == 2:
            d = rng.randbytes(rng.randint(1, 200))
        else:
            d = MAGIC + rng.randbytes(rng.randint(0, 10))  # a mesh header cut short
        if d[:4] != CONTROL_MAGIC and (d[:4] != MAGIC or len(d) < 18):
            return d


def forged_control(rng: random.Random, mission_id: int, receiver: int) -> tuple[str, bytes]:
    """A kill / eor / end for ``receiver``: plain JSON (as in the issue) or sealed with a wrong key."""
    obj: dict[str, Any] = rng.choice(
        [{"type": "kill"}, {"type": "end"}, {"type": "eor", "step": rng.randrange(1000), "round": rng.randrange(2)}]
    )
    if rng.random() < 0.5:
        return "plain", json.dumps(obj).encode()
    return "sealed", seal(rng.randbytes(32), mission_id, receiver, rng.randrange(1, 2**40), obj)
