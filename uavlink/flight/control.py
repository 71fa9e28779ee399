"""Authenticated host -> agent control messages (tick, eor, kill, end).

Pure protocol logic, no sockets: :class:`ControlSender` (host side) seals a JSON object for one
agent, :class:`ControlReceiver` (agent side) turns bytes into the object or a typed error, and
counts everything.

Wire format (big-endian header)::

    offset size  field
    0      4     magic b"UVLC"
    4      1     version (1)
    5      4     mission id (u32)
    9      2     receiver (agent index, u16)
    11     8     sequence number (u64, per receiver, from 1)
    19     n     JSON object (UTF-8)
    ..     16    tag = HMAC-SHA256(down_key[receiver], everything before)[:16]

The tag is under the receiver's downlink key (``keys.down_key``), which only the host and that
agent hold, so a stray process cannot forge a kill, and a message sealed for agent j is rejected
by agent k (wrong key, and the receiver field is checked too). Replay protection: a sequence
number is accepted once, and only within ``window`` of the highest seen (so a datagram the kernel
reorders slightly still counts, a recorded one replayed later does not).

Exception tree::

    ControlError
    +-- ControlDecodeError     not a control message, truncated, bad JSON, wrong receiver/mission
    +-- ControlAuthError       the tag does not verify
    +-- ControlReplayError     this sequence number was accepted before, or is older than the window
"""
from __future__ import annotations

import hashlib
import hmac
import json
import struct
from dataclasses import dataclass, field, fields
from typing import Any

CONTROL_MAGIC = b"UVLC"
VERSION = 1
HEADER = struct.Struct(">4sBIHQ")
TAG_SIZE = 16


class ControlError(Exception):
    pass


class ControlDecodeError(ControlError):
    pass


class ControlAuthError(ControlError):
    pass


class ControlReplayError(ControlError):
    pass


def _tag(key: bytes, body: bytes) -> bytes:
    return hmac.new(key, body, hashlib.sha256).digest()[:TAG_SIZE]


def seal(key: bytes, mission_id: int, receiver: int, seq: int, obj: dict[str, Any]) -> bytes:
    body = HEADER.pack(CONTROL_MAGIC, VERSION, mission_id & 0xFFFFFFFF, receiver, seq) \
        + json.dumps(obj, separators=(",", ":")).encode()
    return body + _tag(key, body)


@dataclass
class ControlSender:
    """The host's side: one sequence counter per agent (call it under the host's lock, so the order
    of sequence numbers is the order of the datagrams)."""

    down_keys: tuple[bytes, ...]
    mission_id: int
    _seq: dict = field(default_factory=dict)

    def seal(self, receiver: int, obj: dict[str, Any]) -> bytes:
        n = self._seq.get(receiver, 0) + 1
        self._seq[receiver] = n
        return seal(self.down_keys[receiver], self.mission_id, receiver, n, obj)


@dataclass
class ControlCounters:
    received: int = 0
    accepted: int = 0
    rejected_decode: int = 0
    rejected_auth: int = 0
    rejected_replay: int = 0

    @property
    def rejected(self) -> int:
        return self.rejected_decode + self.rejected_auth + self.rejected_replay

    def as_dict(self) -> dict[str, int]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["rejected"] = self.rejected
        return d


@dataclass
class ControlReceiver:
    """One agent's receive side of the control channel."""

    key: bytes
    mission_id: int
    receiver: int
    window: int = 1024
    counters: ControlCounters = field(default_factory=ControlCounters)
    _high: int = 0
    _seen: set = field(default_factory=set)

    def accept(self, data: bytes) -> dict[str, Any]:
        c = self.counters
        c.received += 1
        try:
            obj, seq = self._decode(data)
        except ControlDecodeError:
            c.rejected_decode += 1
            raise
        except ControlAuthError:
            c.rejected_auth += 1
            raise
        if seq <= self._high - self.window or seq in self._seen:
            c.rejected_replay += 1
            raise ControlReplayError(f"sequence number {seq} seen before or too old (newest {self._high})")
        self._seen.add(seq)
        if seq > self._high:
            self._high = seq
            if len(self._seen) > 2 * self.window:
                self._seen = {s for s in self._seen if s > self._high - self.window}
        c.accepted += 1
        return obj

    def _decode(self, data: bytes) -> tuple[dict[str, Any], int]:
        if len(data) < HEADER.size + TAG_SIZE:
            raise ControlDecodeError(f"{len(data)} bytes, shorter than a control message")
        magic, version, mid, receiver, seq = HEADER.unpack_from(data)
        if magic != CONTROL_MAGIC or version != VERSION:
            raise ControlDecodeError(f"magic {magic!r} version {version}")
        body, tag = data[:-TAG_SIZE], data[-TAG_SIZE:]
        # Authenticate before looking at the content: nothing unauthenticated is parsed as JSON.
        if not hmac.compare_digest(tag, _tag(self.key, body)):
            raise ControlAuthError(f"bad tag on a control message (claimed receiver {receiver}, seq {seq})")
        if mid != self.mission_id or receiver != self.receiver:
            raise ControlDecodeError(f"for mission {mid:#010x} receiver {receiver}, "
                                     f"this is {self.mission_id:#010x} receiver {self.receiver}")
        try:
            obj = json.loads(body[HEADER.size:])
        except ValueError:
            raise ControlDecodeError("the body is not JSON") from None
        if not isinstance(obj, dict) or not isinstance(obj.get("type"), str):
            raise ControlDecodeError("the body is not a control object")
        return obj, seq
