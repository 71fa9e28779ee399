"""Pre-built MAVLink 2 framing for the high-rate messages: the same bytes as pymavlink, less Python.

pymavlink's ``MAVLink.<name>_encode(...)`` builds a message object, and ``msg.pack(mav)`` builds a
header object, a bytearray and a CRC object for every frame (about 3.3 us here; this path 1.1 us). At 254 vehicles the
streams send about 50 000 frames a second, so the telemetry path packs frames itself: one cached
:class:`struct.Struct` per message (pymavlink's own ``unpacker``, fields in wire order), the
MAVLink 2 trailing-zero truncation, a 9-byte header and the X.25 CRC with the message's CRC extra.
:func:`packer` builds one per message class, from pymavlink's class attributes, so the field order,
array lengths, extension defaults and CRC extra cannot drift from the dialect. The test
``test_frames.py`` compares every packer with pymavlink, byte for byte, over random values.

Unsigned only: a signed frame needs pymavlink's signing state, and :class:`~autopilot_sim.outbox.Outbox`
falls back to pymavlink when signing is on. No socket, no clock.
"""

from __future__ import annotations

import inspect
import struct
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

try:  # pymavlink's own fast path uses the same function
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - pymavlink then falls back to its Python CRC, and so do we
    _mcrf4xx = None

__all__ = ["FramePacker", "packer", "crc_x25"]

MAV = mavlink
_HEADER = struct.Struct("<BBBBBBHB")  # len, incompat, compat, seq, sysid, compid, msgid low 16, msgid high 8
_CRC = struct.Struct("<H")
_STX = b"\xfd"


def crc_x25(body: bytes, crc_extra: int) -> int:
    """MAVLink's CRC-16/MCRF4XX over ``body`` (the frame after the STX byte) plus the CRC extra byte."""
    if _mcrf4xx is not None:
        return _mcrf4xx(bytes((crc_extra,)), _mcrf4xx(body, 0xFFFF))
    crc = MAV.x25crc(body)
    crc.accumulate(bytes((crc_extra,)))
    return crc.crc


class FramePacker:
    """Frames of one message type. ``payload(*args)`` takes the arguments of pymavlink's
    ``<name>_encode`` (same order, same defaults) and returns the untruncated payload;
    :meth:`frame` adds the header and CRC; :meth:`message` builds pymavlink's message object (the
    signed fallback)."""

    __slots__ = ("name", "msg_cls", "msgid", "crc_extra", "payload", "_msgid_lo", "_msgid_hi")

    def __init__(self, msg_cls: type) -> None:
        self.msg_cls = msg_cls
        self.name = msg_cls.msgname
        self.msgid = int(msg_cls.id)
        self.crc_extra = int(msg_cls.crc_extra)
        self._msgid_lo, self._msgid_hi = self.msgid & 0xFFFF, self.msgid >> 16
        self.payload = _payload_fn(msg_cls)

    def message(self, *args):
        return self.msg_cls(*args)

    def frame(self, seq: int, sysid: int, compid: int, *args) -> bytes:
        """One unsigned MAVLink 2 frame, byte for byte what ``mav.<name>_encode(*args).pack(mav)`` gives."""
        p = self.payload(*args)
        n = len(p)
        if p[n - 1] == 0:  # MAVLink 2 strips trailing zeros, keeping at least one byte
            p = p.rstrip(b"\x00") or p[:1]
            n = len(p)
        body = _HEADER.pack(n, 0, 0, seq, sysid, compid, self._msgid_lo, self._msgid_hi) + p
        return b"".join((_STX, body, _CRC.pack(crc_x25(body, self.crc_extra))))


def _payload_fn(msg_cls: type) -> Callable[..., bytes]:
    """Compile ``f(<encode args>) -> msg_cls.unpacker.pack(<fields in wire order, arrays flattened>)``."""
    params = list(inspect.signature(msg_cls.__init__).parameters.values())[1:]
    names = [p.name for p in params]
    if sorted(names) != sorted(msg_cls.fieldnames):
        raise TypeError(f"{msg_cls.__name__}: constructor arguments {names} are not its fields")
    wire = []
    for name, n in zip(msg_cls.ordered_fieldnames, msg_cls.array_lengths):
        if n:
            wire.extend(f"{name}[{k}]" for k in range(n))
        else:
            wire.append(name)
    if "s" in msg_cls.unpacker.format:
        raise TypeError(f"{msg_cls.__name__}: text fields are not packed here (use pymavlink)")
    sig = ", ".join(p.name if p.default is p.empty else f"{p.name}={p.default!r}" for p in params)
    src = f"def payload({sig}):\n    return _pack({', '.join(wire)})\n"
    ns: dict[str, object] = {"_pack": msg_cls.unpacker.pack}
    exec(compile(src, f"<autopilot_sim.frames {msg_cls.msgname}>", "exec"), ns)  # noqa: S102 - fixed source
    return ns["payload"]  # type: ignore[return-value]


_CACHE: dict[str, FramePacker] = {}


def packer(name: str) -> FramePacker:
    """The (shared, stateless) packer of message ``name``, e.g. ``packer("ATTITUDE")``."""
    pk = _CACHE.get(name)
    if pk is None:
        cls = getattr(MAV, f"MAVLink_{name.lower()}_message")
        pk = _CACHE[name] = FramePacker(cls)
    return pk
