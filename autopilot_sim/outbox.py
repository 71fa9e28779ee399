"""The vehicle's outgoing side: one pymavlink encoder writing into a list of frames.

Every module that speaks (commander's STATUSTEXTs, the receiver's ACKs and PARAM_VALUEs, the
stream senders) goes through one :class:`Outbox`, so sequence numbers, signing and the tx
counters stay in one place. No socket: the run loop collects the frames with :meth:`take`.

The periodic telemetry goes through :meth:`Outbox.send_packed`, which frames with a pre-built
:class:`~autopilot_sim.frames.FramePacker` (the same bytes as pymavlink, a third of the time) and falls
back to pymavlink's encoder when signing is on.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from .counters import Counters
from .frames import FramePacker

__all__ = ["Outbox"]

MAV = mavlink


class _Sink:
    """File-like object for pymavlink's MAVLink(file)."""

    __slots__ = ("frames",)

    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, buf) -> None:
        self.frames.append(bytes(buf))


class Outbox:
    def __init__(self, sysid: int, compid: int, counters: Counters, statustext_min_interval_s: float) -> None:
        self._sink = _Sink()
        self.mav = MAV.MAVLink(self._sink, srcSystem=sysid, srcComponent=compid)
        self.counters = counters
        self.statustext_min_interval_s = statustext_min_interval_s
        self._text_last: dict[str, float] = {}

    def take(self) -> list[bytes]:
        """Return and forget the frames produced since the last call (one MAVLink frame each)."""
        frames = self._sink.frames
        if frames:
            self._sink.frames = []
        return frames

    def send(self, msg) -> None:
        mav = self.mav
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        self._sink.frames.append(buf)
        c = self.counters
        c.tx_messages += 1
        c.tx_bytes += len(buf)

    def send_packed(self, pk: FramePacker, *args) -> None:
        """Send message ``pk`` with the arguments of pymavlink's ``<name>_encode``."""
        mav = self.mav
        if mav.signing.sign_outgoing:
            self.send(pk.message(*args))
            return
        seq = mav.seq
        buf = pk.frame(seq, mav.srcSystem, mav.srcComponent, *args)
        mav.seq = (seq + 1) & 0xFF
        self._sink.frames.append(buf)
        c = self.counters
        c.tx_messages += 1
        c.tx_bytes += len(buf)

    def statustext(self, severity: int, text: str, now_s: float, key: str | None = None) -> None:
        """Send a STATUSTEXT (at most once per ``statustext_min_interval_s`` for the same key)."""
        k = key or text
        last = self._text_last.get(k)
        if last is not None and now_s - last < self.statustext_min_interval_s:
            self.counters.statustext_suppressed += 1
            return
        self._text_last[k] = now_s
        self.counters.statustext_sent += 1
        self.send(self.mav.statustext_encode(severity, text.encode("ascii", "replace")[:50]))

    def ack(self, command: int, result: int, src: tuple[int, int]) -> None:
        self.send(self.mav.command_ack_encode(command, result, 0, 0, src[0], src[1]))
