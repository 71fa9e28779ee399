"""Thin UDP transport: one non-blocking socket per vehicle. Moves bytes only."""

from __future__ import annotations

import socket

__all__ = ["UdpEndpoint", "pack_datagrams", "MAX_DATAGRAM_BYTES"]

MAX_DATAGRAM_BYTES = 1400
Addr = tuple[str, int]


def pack_datagrams(frames: list[bytes], limit: int = MAX_DATAGRAM_BYTES) -> list[bytes]:
    """Concatenate frames into datagrams of at most ``limit`` bytes, splitting only between frames
    (PX4 also packs several messages into one datagram)."""
    if len(frames) == 1:
        return frames
    out: list[bytes] = []
    cur: list[bytes] = []
    size = 0
    for f in frames:
        n = len(f)
        if size + n > limit and cur:
            out.append(b"".join(cur))
            cur, size = [], 0
        cur.append(f)
        size += n
    if cur:
        out.append(b"".join(cur))
    return out


class UdpEndpoint:
    """Listens on ``bind``; sends to the fixed ``remote`` and, with ``reply_to_sender``, to the peer.

    The peer is the source of the last datagram that held a valid frame for this vehicle (the caller
    says so with :meth:`note_valid_sender`), as PX4 does: a datagram of garbage, or one signed with
    the wrong key, never redirects the telemetry stream."""

    def __init__(self, bind: Addr, remote: Addr, reply_to_sender: bool = True) -> None:
        self.bind_addr = bind
        self.remote = remote
        self.reply_to_sender = reply_to_sender
        self.last_sender: Addr | None = None
        self.send_errors = 0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            self.sock.bind(bind)
        except OSError as e:
            self.sock.close()
            raise OSError(e.errno, f"cannot bind UDP {bind[0]}:{bind[1]}: {e.strerror}") from e
        self.sock.setblocking(False)

    def fileno(self) -> int:
        return self.sock.fileno()

    def recv_all(self, max_datagrams: int = 256) -> list[tuple[bytes, Addr]]:
        out = []
        sock = self.sock
        for _ in range(max_datagrams):
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.send_errors += 1  # e.g. ICMP errors reported on the socket
                break
            out.append((data, addr))
        return out

    def note_valid_sender(self, addr: Addr) -> None:
        self.last_sender = addr

    def send(self, datagrams: list[bytes]) -> None:
        sock = self.sock
        ls = self.last_sender
        if ls is None or not self.reply_to_sender or ls == self.remote:
            remote = self.remote
            for d in datagrams:
                try:
                    sock.sendto(d, remote)
                except OSError:
                    self.send_errors += 1
            return
        targets = (self.remote, ls)
        for d in datagrams:
            for t in targets:
                try:
                    sock.sendto(d, t)
                except OSError:
                    self.send_errors += 1

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass
