"""What every authenticated datagram of a flight shares: the tag, the replay window and the fates.

The mesh (``mesh.py``: agent -> radio -> agent), the radio's check of what agents send
(``uavlink.flight.host.radio``) and the control plane (``control.py``: host -> agent) each have their
own header, but they end the same way and are checked the same way:

* **tag**: ``HMAC-SHA256(key, everything before the tag)[:16]`` appended to the datagram
  (:func:`seal`), checked in constant time before anything of the body is trusted (:func:`verify`);
* **replay window**: an identifier is accepted once, and only while its position (a mesh step, a
  control sequence number) is within the window of the newest one (:class:`ReplayWindow`);
* **fate**: every datagram that is not accepted is counted under one counter per reason
  (:data:`FATE_COUNTER`, :func:`count_rejection`), so the mesh, the radio and the control plane report
  rejections by the same names.
"""

from __future__ import annotations

import hashlib
import hmac
from collections.abc import Hashable
from dataclasses import dataclass, field

TAG_SIZE = 16

# Why a datagram was not accepted. Each protocol's exception classes carry one of these as ``fate``.
FATE_DECODE = "decode"
FATE_AUTH = "auth"
FATE_MISSION = "mission"
FATE_REPLAY = "replay"
FATE_STALE = "stale"

FATE_COUNTER: dict[str, str] = {
    FATE_DECODE: "rejected_decode",
    FATE_AUTH: "rejected_auth",
    FATE_MISSION: "rejected_mission",
    FATE_REPLAY: "rejected_replay",
    FATE_STALE: "rejected_stale",
}
"""The counter field each fate is counted under (a counters class without that field counts it nowhere
but in ``rejected``)."""


def tag(key: bytes, body: bytes) -> bytes:
    """The truncated HMAC-SHA256 tag of ``body`` under ``key``."""
    return hmac.new(key, body, hashlib.sha256).digest()[:TAG_SIZE]


def seal(key: bytes, body: bytes) -> bytes:
    """``body`` with its tag appended: the datagram as it goes on the wire."""
    return body + tag(key, body)


def verify(key: bytes, data: bytes) -> bool:
    """Whether the last TAG_SIZE bytes of ``data`` are the tag of the rest under ``key`` (constant time)."""
    return len(data) >= TAG_SIZE and hmac.compare_digest(data[-TAG_SIZE:], tag(key, data[:-TAG_SIZE]))


def retag(key: bytes, data: bytes) -> bytes:
    """``data`` (an authenticated datagram) with its tag replaced by one under ``key``; the body is
    unchanged, bit for bit (the radio's copy of a mesh message for one receiver)."""
    return seal(key, data[:-TAG_SIZE])


def count_rejection(counters: object, fate: str) -> None:
    """Count one datagram rejected for ``fate``: in the fate's own counter (when the counters have it) and,
    when ``rejected`` is a plain field (not a sum computed from the others), in ``rejected`` too."""
    name = FATE_COUNTER[fate]
    if hasattr(counters, name):
        setattr(counters, name, getattr(counters, name) + 1)
    if not isinstance(getattr(type(counters), "rejected", None), property):
        counters.rejected += 1  # type: ignore[attr-defined]


@dataclass
class ReplayWindow:
    """Accept each identifier once, and only within ``span`` positions of the reference.

    ``admit(ident, pos, ref)`` answers None (accepted, and remembered), FATE_STALE (``pos`` is older than
    ``ref - span``: too old to tell a replay from a late original, so refused) or FATE_REPLAY (admitted
    before). With ``follow_newest`` the reference is never below the newest position admitted so far.
    Memory stays bounded: past ``prune_at`` remembered identifiers, those that can only ever be stale
    from now on are forgotten (so forgetting never changes an answer), each time the newest position
    rises (``follow_newest``) or on every admit (otherwise).
    """

    span: int
    prune_at: int
    follow_newest: bool = True
    newest: int = -1
    _seen: dict[Hashable, int] = field(default_factory=dict)

    def reference(self, ref: int | None = None) -> int:
        given = -1 if ref is None else ref
        return max(self.newest, given) if self.follow_newest else given

    def admit(self, ident: Hashable, pos: int, ref: int | None = None) -> str | None:
        at = self.reference(ref)
        if pos < at - self.span:
            return FATE_STALE
        if ident in self._seen:
            return FATE_REPLAY
        self._seen[ident] = pos
        raised = pos > self.newest
        self.newest = max(self.newest, pos)
        if len(self._seen) > self.prune_at and (raised or not self.follow_newest):
            # Below min(newest, reference) - span a position is stale for every later call: the newest
            # position never falls, and a caller's own reference (the radio's current step) never falls.
            low = min(self.newest, at if not self.follow_newest else self.newest) - self.span
            self._seen = {k: p for k, p in self._seen.items() if p >= low}
        return None
