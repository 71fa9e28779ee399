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
    19     n     body: version 1 a JSON object (UTF-8); version 2 a binary tick (below)
    ..     16    tag = HMAC-SHA256(down_key[receiver], everything before)[:16]

The tick, sent to every agent every period, is the one message whose JSON costs time at scale
(a swarm's host encodes M of them per period, with the sensed nodes' and UAVs' states). It goes as
version 2, little-endian::

    i64 t_ms, i64 period, i64 step, u8 phase (0 startup, 1 mission, 2 done), f64 alt_m,
    u8 has_start_xy, f64[2] start_xy, u16 n, u16 u,
    u16[n] node_idx, f32[n, 2] node_pos, f32[n, 2] node_vel, u16[u] uav_idx, f32[u, 2] uav_pos, f32[u, 2] uav_vel

float32 is what the agent computes with (the JSON's float64 values were cast to float32 on arrival),
so a binary tick gives the agent exactly the inputs the JSON tick gave. A tick with any other key
goes as JSON (version 1).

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

import numpy as np

CONTROL_MAGIC = b"UVLC"
VERSION = 1
VERSION_TICK = 2
HEADER = struct.Struct(">4sBIHQ")
TAG_SIZE = 16
_TICK = struct.Struct("<qqqBdBddHH")
_PHASES = ("startup", "mission", "done")
_TICK_KEYS = frozenset(("type", "t_ms", "period", "phase", "step", "alt_m", "start_xy", "node_idx", "node_pos",
                        "node_vel", "uav_idx", "uav_pos", "uav_vel"))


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


def encode_tick(obj: dict[str, Any]) -> bytes | None:
    """The binary body of a tick (see the module docstring), or None when ``obj`` is not one it can carry."""
    if obj.get("type") != "tick" or not _TICK_KEYS.issuperset(obj) or obj.get("phase") not in _PHASES:
        return None
    start = obj.get("start_xy")
    idx = np.asarray(obj.get("node_idx", ()), np.int64)
    uidx = np.asarray(obj.get("uav_idx", ()), np.int64)
    n, u = idx.size, uidx.size
    if (n and (idx.min() < 0 or idx.max() > 0xFFFF)) or (u and (uidx.min() < 0 or uidx.max() > 0xFFFF)):
        return None
    head = _TICK.pack(int(obj["t_ms"]), int(obj.get("period", 0)), int(obj.get("step", 0)),
                      _PHASES.index(obj["phase"]), float(obj.get("alt_m", 0.0)), start is not None,
                      *(float(v) for v in (start if start is not None else (0.0, 0.0))), n, u)
    arr = lambda k, m: np.asarray(obj.get(k, ()), "<f4").reshape(m, 2).tobytes()  # noqa: E731
    return b"".join((head, idx.astype("<u2").tobytes(), arr("node_pos", n), arr("node_vel", n),
                     uidx.astype("<u2").tobytes(), arr("uav_pos", u), arr("uav_vel", u)))


def decode_tick(body: bytes) -> dict[str, Any]:
    """The tick object of a binary body (arrays as numpy: int64 indices, float32 [k, 2] states)."""
    if len(body) < _TICK.size:
        raise ControlDecodeError(f"a binary tick of {len(body)} bytes, shorter than its header")
    t_ms, period, step, phase, alt, has_start, sx, sy, n, u = _TICK.unpack_from(body)
    if phase >= len(_PHASES):
        raise ControlDecodeError(f"a binary tick with phase code {phase}")
    if len(body) != _TICK.size + 18 * (n + u):
        raise ControlDecodeError(f"a binary tick of {len(body)} bytes for {n} nodes and {u} UAVs")
    off = _TICK.size

    def take(dtype: str, count: int, shape: tuple[int, ...]) -> np.ndarray:
        nonlocal off
        size = np.dtype(dtype).itemsize * count
        a = np.frombuffer(body, dtype, count, off).reshape(shape)
        off += size
        return a

    obj: dict[str, Any] = {"type": "tick", "t_ms": t_ms, "period": period, "phase": _PHASES[phase], "step": step,
                           "alt_m": alt}
    if has_start:
        obj["start_xy"] = [sx, sy]
    if _PHASES[phase] == "mission":
        obj["node_idx"] = take("<u2", n, (n,)).astype(np.int64)
        obj["node_pos"] = take("<f4", 2 * n, (n, 2)).astype(np.float32)
        obj["node_vel"] = take("<f4", 2 * n, (n, 2)).astype(np.float32)
        obj["uav_idx"] = take("<u2", u, (u,)).astype(np.int64)
        obj["uav_pos"] = take("<f4", 2 * u, (u, 2)).astype(np.float32)
        obj["uav_vel"] = take("<f4", 2 * u, (u, 2)).astype(np.float32)
    return obj


def seal(key: bytes, mission_id: int, receiver: int, seq: int, obj: dict[str, Any]) -> bytes:
    tick = encode_tick(obj)
    version, payload = (VERSION, json.dumps(obj, separators=(",", ":")).encode()) if tick is None \
        else (VERSION_TICK, tick)
    body = HEADER.pack(CONTROL_MAGIC, version, mission_id & 0xFFFFFFFF, receiver, seq) + payload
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
        if magic != CONTROL_MAGIC or version not in (VERSION, VERSION_TICK):
            raise ControlDecodeError(f"magic {magic!r} version {version}")
        body, tag = data[:-TAG_SIZE], data[-TAG_SIZE:]
        # Authenticate before looking at the content: nothing unauthenticated is parsed as JSON.
        if not hmac.compare_digest(tag, _tag(self.key, body)):
            raise ControlAuthError(f"bad tag on a control message (claimed receiver {receiver}, seq {seq})")
        if mid != self.mission_id or receiver != self.receiver:
            raise ControlDecodeError(f"for mission {mid:#010x} receiver {receiver}, "
                                     f"this is {self.mission_id:#010x} receiver {self.receiver}")
        if version == VERSION_TICK:
            return decode_tick(body[HEADER.size:]), seq
        try:
            obj = json.loads(body[HEADER.size:])
        except ValueError:
            raise ControlDecodeError("the body is not JSON") from None
        if not isinstance(obj, dict) or not isinstance(obj.get("type"), str):
            raise ControlDecodeError("the body is not a control object")
        return obj, seq
