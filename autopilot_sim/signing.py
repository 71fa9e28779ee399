"""MAVLink 2 message signing: our own incoming check, and the outgoing timestamp.

Why not pymavlink's ``check_signature``: it stores a frame's timestamp as the stream's newest
*before* it compares the signature, so one frame with the signed flag, a client's link id and a
timestamp of 2**48 - 2, whatever its signature, makes every later genuine frame of that stream
look like a replay: a permanent lockout. Here the order is the one the MAVLink signing
spec implies: a frame changes signing state only after its signature verifies.

:meth:`Signing.check` takes one raw frame (bytes in, a verdict out, no socket, no clock):

* ``OK``         signed with our key, timestamp newer than the stream's (stream = link id,
                 source system, source component); the stream's timestamp and ours advance.
* ``UNSIGNED``   no signature block (MAVLink 1, or MAVLink 2 without the signed flag). Nothing
                 is accepted unsigned while signing is on, HEARTBEAT included.
* ``BAD``        the signature does not verify (wrong key, or a corrupted frame).
* ``REPLAYED``   the signature verifies, but the timestamp is not newer than the stream's last
                 one, or a new stream starts more than a minute behind our clock.

Outgoing frames are signed by pymavlink's encoder (that side only writes); :meth:`advance` keeps
its timestamp at least the sim time since the signing epoch (2015-01-01).
"""

from __future__ import annotations

import hashlib
import hmac

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["Signing", "OK", "UNSIGNED", "BAD", "REPLAYED", "SIGNING_EPOCH_UNIX_S", "frame_signature"]

MAV = mavlink
SIGNING_EPOCH_UNIX_S = 1420070400.0  # 2015-01-01T00:00:00Z, MAVLink signing timestamp origin
SIGNATURE_BLOCK = 13  # link id (1) + timestamp (6) + signature (6)
NEW_STREAM_MAX_BEHIND = 6000 * 1000  # 60 s in 10 us units (the MAVLink spec's rule for a new stream)
OK, UNSIGNED, BAD, REPLAYED = "ok", "unsigned", "bad_signature", "replayed"


def frame_signature(key: bytes, frame_without_signature: bytes) -> bytes:
    """The 48-bit signature: SHA-256(key + header + payload + CRC + link id + timestamp)[:6]."""
    return hashlib.sha256(key + frame_without_signature).digest()[:6]


class Signing:
    """Signing state of one vehicle: the key, our timestamp, each incoming stream's newest timestamp."""

    def __init__(self, key: bytes, epoch_unix_s: float, encoder) -> None:
        if len(key) != 32:
            raise ValueError("signing_key: must be exactly 32 bytes")
        self.key = bytes(key)
        self._ts0 = max(0, int((epoch_unix_s - SIGNING_EPOCH_UNIX_S) * 1e5))
        self._enc = encoder
        encoder.signing.secret_key = self.key
        encoder.signing.link_id = 0
        encoder.signing.timestamp = self._ts0
        encoder.signing.sign_outgoing = True
        self.streams: dict[tuple[int, int, int], int] = {}

    @property
    def timestamp(self) -> int:
        """Our current signing timestamp (10 us units since the signing epoch); outgoing frames use it."""
        return self._enc.signing.timestamp

    def advance(self, now_s: float) -> None:
        ts = self._ts0 + int(now_s * 1e5)
        if ts > self._enc.signing.timestamp:
            self._enc.signing.timestamp = ts

    def check(self, frame: bytes) -> str:
        if (
            len(frame) < 10 + 2 + SIGNATURE_BLOCK
            or frame[0] != MAV.PROTOCOL_MARKER_V2
            or not (frame[2] & MAV.MAVLINK_IFLAG_SIGNED)
        ):
            return UNSIGNED
        if not hmac.compare_digest(frame_signature(self.key, frame[:-6]), frame[-6:]):
            return BAD  # nothing about this frame is trusted, its timestamp least of all
        link_id = frame[-13]
        ts = int.from_bytes(frame[-12:-6], "little")
        stream = (link_id, frame[5], frame[6])  # link id, source system, source component
        last = self.streams.get(stream)
        if last is not None:
            if ts <= last:
                return REPLAYED
        elif ts + NEW_STREAM_MAX_BEHIND < self.timestamp:
            return REPLAYED
        self.streams[stream] = ts
        if ts > self._enc.signing.timestamp:
            self._enc.signing.timestamp = ts
        return OK
