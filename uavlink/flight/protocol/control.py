"""Authenticated host -> agent control messages (tick, eor, kill, end).

Pure protocol logic, no sockets. Each message is a frozen dataclass that owns its encoding, as a PX4
``.msg`` file defines a topic: :class:`Tick`, :class:`Eor`, :class:`Kill` and :class:`End`.
:class:`ControlSender` (host side) seals a message for one agent; :class:`ControlReceiver` (agent
side) turns bytes into the message (``receive``) or its JSON form (``accept``, for tools and tests)
or a typed error, and counts everything.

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
so a binary tick gives the agent exactly the inputs the JSON tick gave. A tick whose indices do not fit
u16, and a tick object with a key the binary form does not carry, go as JSON (version 1).

The tag (``auth.seal``) is under the receiver's downlink key (``keys.down_key``), which only the host and that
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

import json
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar

import numpy as np

from uavlink.flight.protocol import auth
from uavlink.flight.protocol.auth import TAG_SIZE
from uavlink.flight.protocol.counters import Counters

CONTROL_MAGIC = b"UVLC"
VERSION = 1
VERSION_TICK = 2
HEADER = struct.Struct(">4sBIHQ")
_TICK = struct.Struct("<qqqBdBddHH")
PHASES = ("startup", "mission", "done")
_TICK_KEYS = frozenset(
    (
        "type",
        "t_ms",
        "period",
        "phase",
        "step",
        "alt_m",
        "start_xy",
        "node_idx",
        "node_pos",
        "node_vel",
        "uav_idx",
        "uav_pos",
        "uav_vel",
    )
)
_STATES = ("node_pos", "node_vel", "uav_pos", "uav_vel")
_U16_MAX = 0xFFFF
T = TypeVar("T")


class ControlError(Exception):
    fate = auth.FATE_DECODE


class ControlDecodeError(ControlError):
    fate = auth.FATE_DECODE


class ControlAuthError(ControlError):
    fate = auth.FATE_AUTH


class ControlReplayError(ControlError):
    fate = auth.FATE_REPLAY  # too old and seen before are one counter here


def _index(a: Any) -> np.ndarray:
    return np.array(a, np.int64).reshape(-1)  # a copy: a decoded tick does not keep the datagram


def _states(a: Any, k: int) -> np.ndarray:
    return np.array(a, np.float32).reshape(k, 2)


@dataclass(frozen=True, eq=False)
class Tick:
    """The world's message to one agent every period: the clock, the phase and, in the mission, what the
    agent senses (the nodes' and other UAVs' env-frame positions in m and velocities in m/s, float32)."""

    t_ms: int
    """Sim time of the period boundary, ms."""
    period: int = 0
    phase: str = "startup"
    """startup, mission or done."""
    step: int = 0
    alt_m: float = 0.0
    start_xy: tuple[float, float] | None = None
    """Startup: the agent's start position (env frame, m) to preposition to."""
    node_idx: np.ndarray = field(default_factory=lambda: _index(()))
    node_pos: np.ndarray = field(default_factory=lambda: _states((), 0))
    node_vel: np.ndarray = field(default_factory=lambda: _states((), 0))
    uav_idx: np.ndarray = field(default_factory=lambda: _index(()))
    uav_pos: np.ndarray = field(default_factory=lambda: _states((), 0))
    uav_vel: np.ndarray = field(default_factory=lambda: _states((), 0))
    type: ClassVar[str] = "tick"

    def __post_init__(self) -> None:
        if self.phase not in PHASES:
            raise ValueError(f"tick phase {self.phase!r}, expected one of {PHASES}")
        n, u = _index(self.node_idx), _index(self.uav_idx)
        set_ = object.__setattr__  # normalise once, so every reader gets int64 indices and float32 [k, 2]
        set_(self, "node_idx", n)
        set_(self, "uav_idx", u)
        for name, k in (("node_pos", n.size), ("node_vel", n.size), ("uav_pos", u.size), ("uav_vel", u.size)):
            set_(self, name, _states(getattr(self, name), k))

    def encode(self) -> bytes | None:
        """The binary body (see the module docstring), or None when an index does not fit u16."""
        n, u = self.node_idx, self.uav_idx
        if any(a.size and (a.min() < 0 or a.max() > _U16_MAX) for a in (n, u)):
            return None
        start = self.start_xy if self.start_xy is not None else (0.0, 0.0)
        head = _TICK.pack(
            int(self.t_ms),
            int(self.period),
            int(self.step),
            PHASES.index(self.phase),
            float(self.alt_m),
            self.start_xy is not None,
            float(start[0]),
            float(start[1]),
            n.size,
            u.size,
        )
        return b"".join(
            (
                head,
                n.astype("<u2").tobytes(),
                self.node_pos.astype("<f4").tobytes(),
                self.node_vel.astype("<f4").tobytes(),
                u.astype("<u2").tobytes(),
                self.uav_pos.astype("<f4").tobytes(),
                self.uav_vel.astype("<f4").tobytes(),
            )
        )

    @classmethod
    def decode(cls, body: bytes) -> Tick:
        """The tick of a binary body; ControlDecodeError when it is malformed."""
        if len(body) < _TICK.size:
            raise ControlDecodeError(f"a binary tick of {len(body)} bytes, shorter than its header")
        t_ms, period, step, phase, alt, has_start, sx, sy, n, u = _TICK.unpack_from(body)
        if phase >= len(PHASES):
            raise ControlDecodeError(f"a binary tick with phase code {phase}")
        if len(body) != _TICK.size + 18 * (n + u):
            raise ControlDecodeError(f"a binary tick of {len(body)} bytes for {n} nodes and {u} UAVs")
        start = (sx, sy) if has_start else None
        if PHASES[phase] != "mission":  # only the mission's ticks carry what the agent senses
            return cls(t_ms, period, PHASES[phase], step, alt, start)
        off = _TICK.size
        parts = []
        for dtype, count in (("<u2", n), ("<f4", 2 * n), ("<f4", 2 * n), ("<u2", u), ("<f4", 2 * u), ("<f4", 2 * u)):
            parts.append(np.frombuffer(body, dtype, count, off))
            off += np.dtype(dtype).itemsize * count
        return cls(t_ms, period, PHASES[phase], step, alt, start, *parts)

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (version 1), with the keys the binary form carries."""
        obj: dict[str, Any] = {
            "type": "tick",
            "t_ms": self.t_ms,
            "period": self.period,
            "phase": self.phase,
            "step": self.step,
            "alt_m": self.alt_m,
        }
        if self.start_xy is not None:
            obj["start_xy"] = list(self.start_xy)
        if self.phase == "mission":
            obj.update(
                node_idx=self.node_idx,
                node_pos=self.node_pos,
                node_vel=self.node_vel,
                uav_idx=self.uav_idx,
                uav_pos=self.uav_pos,
                uav_vel=self.uav_vel,
            )
        return obj

    @classmethod
    def from_dict(cls, obj: dict[str, Any]) -> Tick:
        """The tick of a JSON object; KeyError, TypeError or ValueError when it is not one."""
        start = obj.get("start_xy")
        return cls(
            int(obj["t_ms"]),
            int(obj.get("period", 0)),
            str(obj.get("phase", "startup")),
            int(obj.get("step", 0)),
            float(obj.get("alt_m", 0.0)),
            None if start is None else (float(start[0]), float(start[1])),
            *(obj.get(k, ()) for k in ("node_idx", "node_pos", "node_vel", "uav_idx", "uav_pos", "uav_vel")),
        )


@dataclass(frozen=True)
class Eor:
    """The radio's end-of-round marker: every delivery of mesh round (step, round) has been sent."""

    step: int
    round: int
    type: ClassVar[str] = "eor"

    def to_dict(self) -> dict[str, Any]:
        return {"type": "eor", "step": self.step, "round": self.round}

    @classmethod
    def from_dict(cls, obj: dict[str, Any]) -> Eor:
        return cls(int(obj["step"]), int(obj["round"]))


@dataclass(frozen=True)
class Kill:
    """The mission kills this agent: it stops like a crashed companion computer."""

    type: ClassVar[str] = "kill"

    def to_dict(self) -> dict[str, Any]:
        return {"type": "kill"}

    @classmethod
    def from_dict(cls, obj: dict[str, Any]) -> Kill:
        return cls()


@dataclass(frozen=True)
class End:
    """The host is shutting down; ``armed``: whether the agent's vehicle is still armed in the host's truth."""

    armed: bool | None = None
    type: ClassVar[str] = "end"

    def to_dict(self) -> dict[str, Any]:
        return {"type": "end", "armed": self.armed}

    @classmethod
    def from_dict(cls, obj: dict[str, Any]) -> End:
        armed = obj.get("armed")
        return cls(None if armed is None else bool(armed))


ControlMessage = Tick | Eor | Kill | End
MESSAGES: dict[str, Any] = {m.type: m for m in (Tick, Eor, Kill, End)}


def message_from_dict(obj: dict[str, Any]) -> ControlMessage:
    """The typed message of a JSON control object; ControlDecodeError when it is not one."""
    cls = MESSAGES.get(obj.get("type"))  # type: ignore[arg-type]
    if cls is None:
        raise ControlDecodeError(f"unknown control message type {obj.get('type')!r}")
    try:
        msg: ControlMessage = cls.from_dict(obj)
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise ControlDecodeError(f"a malformed {obj.get('type')} message: {exc}") from None
    return msg


def encode_tick(obj: dict[str, Any]) -> bytes | None:
    """The binary body of a tick object, or None when ``obj`` is not one the binary form can carry."""
    if obj.get("type") != "tick" or not _TICK_KEYS.issuperset(obj) or obj.get("phase") not in PHASES:
        return None
    return Tick.from_dict(obj).encode()


def decode_tick(body: bytes) -> dict[str, Any]:
    """The tick object of a binary body (arrays as numpy: int64 indices, float32 [k, 2] states)."""
    return Tick.decode(body).to_dict()


def _payload(msg: ControlMessage | dict[str, Any]) -> tuple[int, bytes]:
    if isinstance(msg, dict):
        tick = encode_tick(msg)
        return (VERSION, json.dumps(msg, separators=(",", ":")).encode()) if tick is None else (VERSION_TICK, tick)
    if isinstance(msg, Tick):
        body = msg.encode()
        if body is not None:
            return VERSION_TICK, body
    obj = msg.to_dict()
    return VERSION, json.dumps(obj, separators=(",", ":"), default=lambda a: np.asarray(a).tolist()).encode()


def seal(key: bytes, mission_id: int, receiver: int, seq: int, msg: ControlMessage | dict[str, Any]) -> bytes:
    """The datagram of one control message (a typed message, or a JSON object as tools and tests write)."""
    version, payload = _payload(msg)
    return auth.seal(key, HEADER.pack(CONTROL_MAGIC, version, mission_id & 0xFFFFFFFF, receiver, seq) + payload)


@dataclass
class ControlSender:
    """The host's side: one sequence counter per agent (call it under the host's lock, so the order
    of sequence numbers is the order of the datagrams)."""

    down_keys: tuple[bytes, ...]
    mission_id: int
    _seq: dict[int, int] = field(default_factory=dict)

    def seal(self, receiver: int, msg: ControlMessage | dict[str, Any]) -> bytes:
        n = self._seq.get(receiver, 0) + 1
        self._seq[receiver] = n
        return seal(self.down_keys[receiver], self.mission_id, receiver, n, msg)


@dataclass
class ControlCounters(Counters):
    received: int = 0
    accepted: int = 0
    rejected_decode: int = 0
    rejected_auth: int = 0
    rejected_replay: int = 0

    @property
    def rejected(self) -> int:
        return self.rejected_decode + self.rejected_auth + self.rejected_replay

    def as_dict(self) -> dict[str, int]:
        return {**super().as_dict(), "rejected": self.rejected}


@dataclass
class ControlReceiver:
    """One agent's receive side of the control channel."""

    key: bytes
    mission_id: int
    receiver: int
    window: int = 1024
    counters: ControlCounters = field(default_factory=ControlCounters)
    _replay: auth.ReplayWindow = field(init=False)

    def __post_init__(self) -> None:
        # "seq <= newest - window" is too old: a span of window - 1 below the newest sequence number
        self._replay = auth.ReplayWindow(self.window - 1, 2 * self.window)

    def receive(self, data: bytes) -> ControlMessage:
        """The typed message of an authenticated datagram (counted), or a counted ControlError."""
        obj = self._open(data, Tick.decode)
        if isinstance(obj, Tick):
            return obj
        try:
            return message_from_dict(obj)
        except ControlDecodeError:
            # authenticated and fresh, but not a message this agent knows: a host bug, counted as such
            self.counters.accepted -= 1
            self.counters.rejected_decode += 1
            raise

    def accept(self, data: bytes) -> dict[str, Any]:
        """The JSON form of an authenticated datagram (counted), or a counted ControlError."""
        return self._open(data, decode_tick)

    def _open(self, data: bytes, tick: Callable[[bytes], T]) -> T | dict[str, Any]:
        """Authenticate, check the receiver, parse (a binary tick with ``tick``), then check freshness.
        Counts the datagram under exactly one fate."""
        c = self.counters
        c.received += 1
        try:
            version, seq = self._check(data)
            payload = data[HEADER.size : -TAG_SIZE]
            obj = tick(payload) if version == VERSION_TICK else self._json(payload)
            if self._replay.admit(seq, seq) is not None:
                raise ControlReplayError(f"sequence number {seq} seen before or too old (newest {self._replay.newest})")
        except ControlError as exc:
            auth.count_rejection(c, exc.fate)
            raise
        c.accepted += 1
        return obj

    def _check(self, data: bytes) -> tuple[int, int]:
        if len(data) < HEADER.size + TAG_SIZE:
            raise ControlDecodeError(f"{len(data)} bytes, shorter than a control message")
        magic, version, mid, receiver, seq = HEADER.unpack_from(data)
        if magic != CONTROL_MAGIC or version not in (VERSION, VERSION_TICK):
            raise ControlDecodeError(f"magic {magic!r} version {version}")
        # Authenticate before looking at the content: nothing unauthenticated is parsed.
        if not auth.verify(self.key, data):
            raise ControlAuthError(f"bad tag on a control message (claimed receiver {receiver}, seq {seq})")
        if mid != self.mission_id or receiver != self.receiver:
            raise ControlDecodeError(
                f"for mission {mid:#010x} receiver {receiver}, this is {self.mission_id:#010x} receiver {self.receiver}"
            )
        return version, seq

    @staticmethod
    def _json(payload: bytes) -> dict[str, Any]:
        try:
            obj = json.loads(payload)
        except ValueError:
            raise ControlDecodeError("the body is not JSON") from None
        if not isinstance(obj, dict) or not isinstance(obj.get("type"), str):
            raise ControlDecodeError("the body is not a control object")
        return obj
