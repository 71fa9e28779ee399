"""The mesh protocol: one authenticated datagram per (sender, step, round).

Pure protocol logic, no sockets (h11 style): :func:`encode_message` turns an
embedding into bytes, :class:`MeshReceiver` turns bytes into accepted
:class:`MeshMessage` objects or typed errors, and counts everything.

Wire format (big-endian header, little-endian float32 payload)::

    offset size  field
    0      4     magic  b"UVLM"
    4      1     version (1)
    5      4     mission id (u32)
    9      2     sender (UAV index, u16)
    11     4     step (u32)
    15     1     round (u8, 0-based)
    16     2     dim (u16)
    18     4*dim embedding, float32 little-endian
    ..     16    tag = HMAC-SHA256(key, header + payload)[:16]

Keys (``keys.py``): an agent tags what it sends with its own uplink key ``up_i``; the radio checks
that tag (and that the source address is agent i's), then re-tags each delivered copy with the
receiver's downlink key ``down_j`` (:func:`retag`). A receiver accepts only tags under its own
``down_j``, so a message it accepts is one the radio delivered to it: an agent-to-radio datagram
relayed straight to an agent (bypassing the SNR decision) fails authentication there.

Exception tree::

    MeshError
    +-- MeshDecodeError          the bytes are not a valid message
    |   +-- TruncatedMessage     shorter than its header says
    |   +-- BadMagic
    |   +-- BadVersion
    |   +-- BadLength            trailing bytes or a dim mismatch
    |   +-- WrongMission         another mission's message
    +-- MeshAuthError            the HMAC tag does not verify (forged or corrupted)
    +-- MeshReplayError
        +-- ReplayedMessage      this (sender, step, round) was accepted before
        +-- StaleMessage         older than the replay window
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass, field

import numpy as np

from uavlink.flight.protocol import auth
from uavlink.flight.protocol.auth import TAG_SIZE, retag
from uavlink.flight.protocol.counters import Counters

__all__ = [
    "MAGIC",
    "VERSION",
    "HEADER",
    "HEADER_SIZE",
    "TAG_SIZE",
    "MeshError",
    "MeshDecodeError",
    "TruncatedMessage",
    "BadMagic",
    "BadVersion",
    "BadLength",
    "WrongMission",
    "MeshAuthError",
    "MeshReplayError",
    "ReplayedMessage",
    "StaleMessage",
    "MeshMessage",
    "MeshCounters",
    "MeshReceiver",
    "mission_id_of",
    "encode_message",
    "retag",
    "peek_header",
    "decode_message",
    "check_uplink",
]

MAGIC = b"UVLM"
VERSION = 1
HEADER = struct.Struct(">4sBIHIBH")
HEADER_SIZE = HEADER.size


class MeshError(Exception):
    """Base of the mesh protocol errors; ``fate`` names the counter a rejection goes to (``auth.FATE_COUNTER``)."""

    fate = auth.FATE_DECODE


class MeshDecodeError(MeshError):
    fate = auth.FATE_DECODE


class TruncatedMessage(MeshDecodeError):
    pass


class BadMagic(MeshDecodeError):
    pass


class BadVersion(MeshDecodeError):
    pass


class BadLength(MeshDecodeError):
    pass


class WrongMission(MeshDecodeError):
    fate = auth.FATE_MISSION


class MeshAuthError(MeshError):
    fate = auth.FATE_AUTH


class MeshReplayError(MeshError):
    fate = auth.FATE_REPLAY


class ReplayedMessage(MeshReplayError):
    fate = auth.FATE_REPLAY


class StaleMessage(MeshReplayError):
    fate = auth.FATE_STALE


@dataclass(frozen=True)
class MeshMessage:
    mission_id: int
    sender: int
    step: int
    round: int
    embedding: np.ndarray
    """float32 [dim]."""

    @property
    def key(self) -> tuple[int, int, int]:
        return (self.sender, self.step, self.round)


def mission_id_of(name: str, seed: int) -> int:
    """A 32-bit id of a mission run (name and seed), carried in every header."""
    return int.from_bytes(hashlib.sha256(f"{name}:{seed}".encode()).digest()[:4], "big")


def encode_message(key: bytes, mission_id: int, sender: int, step: int, rnd: int, embedding: np.ndarray) -> bytes:
    """Bytes of one message. Raises ValueError for values that do not fit the header (our bug, not the peer's)."""
    emb = np.ascontiguousarray(embedding, dtype="<f4").reshape(-1)
    if not (0 <= sender < 2**16 and 0 <= step < 2**32 and 0 <= rnd < 256 and emb.size < 2**16):
        raise ValueError(f"mesh header out of range: sender={sender} step={step} round={rnd} dim={emb.size}")
    return auth.seal(
        key, HEADER.pack(MAGIC, VERSION, mission_id & 0xFFFFFFFF, sender, step, rnd, emb.size) + emb.tobytes()
    )


def peek_header(data: bytes) -> tuple[int, int, int, int, int]:
    """(mission_id, sender, step, round, dim) without authenticating (the radio needs no key)."""
    if len(data) < HEADER_SIZE:
        raise TruncatedMessage(f"{len(data)} bytes, a header is {HEADER_SIZE}")
    magic, version, mid, sender, step, rnd, dim = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise BadMagic(f"magic {magic!r}")
    if version != VERSION:
        raise BadVersion(f"version {version}, expected {VERSION}")
    return mid, sender, step, rnd, dim


def decode_message(key: bytes, data: bytes, mission_id: int | None = None, dim: int | None = None) -> MeshMessage:
    """Parse and authenticate one datagram (no replay check: see :class:`MeshReceiver`)."""
    mid, sender, step, rnd, d = peek_header(data)
    need = HEADER_SIZE + 4 * d + TAG_SIZE
    if len(data) < need:
        raise TruncatedMessage(f"{len(data)} bytes, the header announces {need}")
    if len(data) > need:
        raise BadLength(f"{len(data)} bytes, the header announces {need}")
    if dim is not None and d != dim:
        raise BadLength(f"dim {d}, expected {dim}")
    if not auth.verify(key, data):
        raise MeshAuthError(f"bad HMAC tag from claimed sender {sender} (step {step}, round {rnd})")
    if mission_id is not None and mid != mission_id:
        raise WrongMission(f"mission id {mid:#010x}, expected {mission_id:#010x}")
    emb = np.frombuffer(data, dtype="<f4", count=d, offset=HEADER_SIZE).astype(np.float32)
    return MeshMessage(mid, sender, step, rnd, emb)


def check_uplink(key: bytes, data: bytes, source: int, mission_id: int) -> tuple[int, int]:
    """The radio's check of a datagram from agent ``source``: its (step, round), or a MeshError. The header
    must claim that sender and the tag verify under that agent's uplink key."""
    _mid, claimed, step, rnd, _dim = peek_header(data)
    if claimed != source:
        raise MeshAuthError(f"source is agent {source}, header claims sender {claimed}")
    decode_message(key, data, mission_id)
    return step, rnd


@dataclass
class MeshCounters(Counters):
    """Message counters. The radio fills sent/delivered/dropped_*; receivers fill received/late/rejected."""

    sent: int = 0
    delivered: int = 0
    dropped_snr: int = 0
    dropped_loss: int = 0
    late: int = 0
    rejected: int = 0
    received: int = 0
    rejected_auth: int = 0
    rejected_decode: int = 0
    rejected_replay: int = 0
    rejected_stale: int = 0
    rejected_mission: int = 0


@dataclass
class MeshReceiver:
    """One agent's receive side: authentication, replay protection and counters.

    ``accept`` raises a :class:`MeshError` subclass (after counting it) or
    returns the message. A message of a (step, round) that the agent has
    already closed is accepted by the protocol but the caller counts it late
    with :meth:`count_late`.
    """

    key: bytes
    mission_id: int
    dim: int
    window_steps: int = 20
    counters: MeshCounters = field(default_factory=MeshCounters)
    _replay: auth.ReplayWindow = field(init=False)

    def __post_init__(self) -> None:
        self._replay = auth.ReplayWindow(self.window_steps, 64)

    def accept(self, data: bytes, current_step: int | None = None) -> MeshMessage:
        c = self.counters
        c.received += 1
        try:
            msg = decode_message(self.key, data, self.mission_id, self.dim)
            fate = self._replay.admit(msg.key, msg.step, current_step)
            if fate == auth.FATE_STALE:
                raise StaleMessage(
                    f"step {msg.step} is older than the window "
                    f"({self._replay.reference(current_step)} - {self.window_steps})"
                )
            if fate == auth.FATE_REPLAY:
                raise ReplayedMessage(f"(sender, step, round) = {msg.key} seen before")
        except MeshError as exc:
            auth.count_rejection(c, exc.fate)
            raise
        return msg

    def count_late(self) -> None:
        self.counters.late += 1
