"""MAVLink for the agent: a URL-keyed UDP transport and a socket-free telemetry tracker.

``open_link(url)`` accepts ``udpin:HOST:PORT`` / ``udpin://HOST:PORT`` (bind
and answer whoever talks to us: how a companion computer listens to PX4
SITL's onboard link on 14540 + i) and ``udpout:HOST:PORT`` (send to a fixed
address). :class:`Telemetry` turns decoded messages into state, with no
I/O, so tests can feed it recorded messages.

Over a lossy link (design.md#link-faults) datagrams are lost, late, doubled or
reordered. :class:`SeqTracker` reads each sender's MAVLink sequence numbers:
a frame seen before is a duplicate and is dropped, one older than the newest
is late (it still counts, but it does not overwrite newer state), a jump is
counted as lost frames. LOCAL_POSITION_NED samples are kept in time_boot_ms
order, so ``Telemetry.latest`` is the newest sample whatever the arrival order.

Exceptions::

    LinkError
    +-- BadUrl           the URL cannot be used
    +-- LinkLost         no message from the vehicle for too long (wall guard)
"""

from __future__ import annotations

import asyncio
import fcntl
import math
import re
import struct
import termios
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

MAV = mavlink
AGENT_SYSID = 255
"""The agents' own MAVLink system id: outside the vehicles' 1..M for every M up to 254 (it was 190,
which vehicle 189 of a 254-vehicle swarm owns: that vehicle took its agent's commands for its own echo)."""
LEGACY_AGENT_SYSIDS = (190,)
"""Agent system ids of older runs' tlogs (``uavlink replay`` of a run recorded before the change)."""
AGENT_COMPID = MAV.MAV_COMP_ID_ONBOARD_COMPUTER
VEL_MASK = 0x9C7
"""SET_POSITION_TARGET_LOCAL_NED: velocity and yaw used (what MAVSDK's set_velocity_ned sends)."""
VEL_ACCEL_MASK = 0x807
"""Velocity, acceleration (feedforward, not force) and yaw used: PX4 and ArduPilot take both."""
POS_VEL_ACCEL_MASK = 0x800
"""Position, velocity, acceleration and yaw used (a trajectory point): PX4's position loop adds
MPC_XY_P (p_sp - p) to the velocity feedforward."""

PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED"}
PX4_AUTO = {1: "AUTO.READY", 2: "AUTO.TAKEOFF", 3: "AUTO.LOITER", 4: "AUTO.MISSION", 5: "AUTO.RTL", 6: "AUTO.LAND"}
PX4_OFFBOARD_MAIN = 6


class LinkError(Exception):
    pass


class BadUrl(LinkError):
    pass


class LinkLost(LinkError):
    pass


def px4_mode_name(custom_mode: int) -> str:
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    if main == 4:
        return PX4_AUTO.get(sub, f"AUTO.{sub}")
    return PX4_MAIN.get(main, f"MODE{main}")


def parse_url(url: str) -> tuple[str, str, int]:
    m = re.fullmatch(r"(udpin|udpout|udp)(?::/{0,2}|://)([^:/]+):(\d+)", url.strip())
    if not m:
        raise BadUrl(f"unsupported MAVLink URL {url!r} (expected udpin:HOST:PORT or udpout:HOST:PORT)")
    kind, host, port = m.group(1), m.group(2), int(m.group(3))
    if kind == "udp":
        kind = "udpin"
    if host == "0.0.0.0" and kind == "udpout":
        raise BadUrl(f"{url!r}: udpout needs a destination address")
    return kind, host, port


SEQ_WINDOW = 64
"""Sequence numbers remembered per sender: a frame up to this many behind the newest is a duplicate or
a late (reordered) one; further behind, the sender restarted or a long outage wrapped the 8-bit number."""


@dataclass
class SeqTracker:
    """Classify the frames of each (sysid, compid) by their 8-bit MAVLink sequence number, no I/O.

    :meth:`classify` says ``"new"`` (in order, or after a gap: the gap counts as ``lost``), ``"late"``
    (behind the newest, filling a gap: reordered, no longer lost) or ``"duplicate"`` (seen before)."""

    lost: int = 0
    """Frames never seen (gaps in the sequence), less those that came late."""
    late: int = 0
    duplicates: int = 0
    resyncs: int = 0
    """Jumps too far back to be a reorder (a restarted sender): taken as the new sequence."""
    _state: dict = field(default_factory=dict)

    def classify(self, src: tuple[int, int], seq: int) -> str:
        st = self._state.get(src)
        if st is None:
            self._state[src] = (seq, {seq}, set())
            return "new"
        newest, seen, gaps = st
        ahead = (seq - newest) & 0xFF
        if ahead == 0 or (ahead >= 256 - SEQ_WINDOW and seq in seen):
            self.duplicates += 1
            return "duplicate"
        if ahead >= 256 - SEQ_WINDOW and seq in gaps:
            gaps.discard(seq)
            seen.add(seq)
            self.lost -= 1
            self.late += 1
            return "late"
        if ahead >= 256 - SEQ_WINDOW:
            self.resyncs += 1
            self._state[src] = (seq, {seq}, set())
            return "new"
        for k in range(1, ahead):  # the skipped numbers: lost unless they come late
            gaps.add((newest + k) & 0xFF)
        self.lost += ahead - 1
        seen.add(seq)
        # forget what is out of the window (and so ambiguous after the 8-bit wrap)
        keep = {(seq - k) & 0xFF for k in range(SEQ_WINDOW)}
        self._state[src] = (seq, seen & keep, gaps & keep)
        return "new"

    def as_dict(self) -> dict[str, int]:
        return {"lost": self.lost, "late": self.late, "duplicates": self.duplicates, "resyncs": self.resyncs}


@dataclass
class Sample:
    time_ms: int
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    rx_wall_s: float = 0.0
    """time.monotonic() when the datagram carrying it arrived (0: not from a socket)."""


@dataclass
class Telemetry:
    """What the agent knows about its vehicle, from decoded messages only."""

    sysid: int | None = None
    compid: int = 1
    mode: str = ""
    custom_mode: int = 0
    armed: bool = False
    heartbeats: int = 0
    landed_state: int = 0
    samples: list = field(default_factory=list)  # recent LOCAL_POSITION_NED samples
    acks: dict = field(default_factory=dict)  # command -> (result, count)
    params: dict = field(default_factory=dict)
    statustext: list = field(default_factory=list)
    time_ms: int = 0
    messages: int = 0
    seq: SeqTracker = field(default_factory=SeqTracker)
    late_samples: int = 0
    """LOCAL_POSITION_NED samples that arrived after a newer one (kept in order, never taken as the newest)."""
    duplicate_samples: int = 0
    """LOCAL_POSITION_NED samples with a time_boot_ms already held (dropped)."""
    stale_state: int = 0
    """Late HEARTBEAT / EXTENDED_SYS_STATE frames not applied (older than the state already shown)."""

    def handle(self, msg: Any, rx_wall_s: float = 0.0) -> None:
        t = msg.get_type()
        self.messages += 1
        verdict = self.seq.classify((msg.get_srcSystem(), msg.get_srcComponent()), msg.get_seq())
        if verdict == "duplicate":
            return
        if verdict == "late" and t in ("HEARTBEAT", "EXTENDED_SYS_STATE"):
            self.stale_state += 1  # a reordered old state must not overwrite a newer one
            return
        if t == "HEARTBEAT":
            if msg.type == MAV.MAV_TYPE_GCS or msg.autopilot == MAV.MAV_AUTOPILOT_INVALID:
                return
            if self.sysid is None:
                self.sysid, self.compid = msg.get_srcSystem(), msg.get_srcComponent()
            if msg.get_srcSystem() != self.sysid:
                return
            self.heartbeats += 1
            self.armed = bool(msg.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
            if msg.base_mode & MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                self.custom_mode = msg.custom_mode
                self.mode = px4_mode_name(msg.custom_mode)
        elif self.sysid is not None and msg.get_srcSystem() != self.sysid:
            return
        elif t == "LOCAL_POSITION_NED":
            s = Sample(int(msg.time_boot_ms), (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz), rx_wall_s)
            self.add_sample(s)
        elif t == "COMMAND_ACK":
            r, n = self.acks.get(msg.command, (None, 0))
            self.acks[msg.command] = (msg.result, n + 1)
        elif t == "PARAM_VALUE":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
            self.params[name.rstrip("\x00")] = msg.param_value
        elif t == "EXTENDED_SYS_STATE":
            self.landed_state = msg.landed_state
        elif t == "STATUSTEXT":
            self.statustext.append(msg.text)
            del self.statustext[:-20]
        elif hasattr(msg, "time_boot_ms"):
            self.time_ms = max(self.time_ms, int(msg.time_boot_ms))

    def add_sample(self, s: Sample) -> None:
        """Keep ``s`` in time_boot_ms order: a late sample goes where it belongs, a repeated stamp is dropped."""
        ss = self.samples
        if ss and s.time_ms <= ss[-1].time_ms:
            if any(x.time_ms == s.time_ms for x in ss):
                self.duplicate_samples += 1
                return
            self.late_samples += 1
            k = len(ss)
            while k > 0 and ss[k - 1].time_ms > s.time_ms:
                k -= 1
            ss.insert(k, s)
        else:
            ss.append(s)
        if len(ss) > 64:
            del ss[:32]
        self.time_ms = max(self.time_ms, s.time_ms)

    def link_stats(self) -> dict[str, int]:
        """What the link did, as the telemetry saw it (sequence numbers and samples)."""
        return {
            **self.seq.as_dict(),
            "late_samples": self.late_samples,
            "duplicate_samples": self.duplicate_samples,
            "stale_state": self.stale_state,
        }

    @property
    def latest(self) -> Sample | None:
        return self.samples[-1] if self.samples else None

    def sample_at(self, t_ms: int, tol_ms: int = 1) -> Sample | None:
        """The sample stamped ``t_ms`` (within ``tol_ms``: time_boot_ms truncates), else the newest one
        after it, else None."""
        for s in self.samples:
            if abs(s.time_ms - t_ms) <= tol_ms:
                return s
        s = self.latest
        return s if s is not None and s.time_ms >= t_ms else None

    @property
    def altitude_m(self) -> float:
        s = self.latest
        return -s.pos_ned_m[2] if s else math.nan


class _Proto(asyncio.DatagramProtocol):
    def __init__(self, on_data: Callable[[bytes, Any], None]) -> None:
        self.on_data = on_data
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: Any) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.on_data(data, addr)

    def error_received(self, exc: Exception) -> None:  # ICMP unreachable while the peer is not up yet
        pass


class MavLink:
    """One MAVLink UDP link (its own socket) feeding a :class:`Telemetry` and a callback."""

    def __init__(
        self,
        url: str,
        on_message: Callable[[Any], None] | None = None,
        sysid: int = AGENT_SYSID,
        compid: int = AGENT_COMPID,
    ) -> None:
        self.kind, self.host, self.port = parse_url(url)
        self.url = url
        self.telemetry = Telemetry()
        self.mav = MAV.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.peer: Any = None if self.kind == "udpin" else (self.host, self.port)
        self.on_message = on_message
        self.transport: asyncio.DatagramTransport | None = None
        self.sent = 0
        self.last_rx_wall = 0.0
        self.rx_datagrams = 0

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        proto = _Proto(self._on_data)
        try:
            if self.kind == "udpin":
                self.transport, _ = await loop.create_datagram_endpoint(
                    lambda: proto, local_addr=(self.host, self.port)
                )
            else:
                self.transport, _ = await loop.create_datagram_endpoint(lambda: proto, remote_addr=self.peer)
        except OSError as exc:
            raise LinkError(f"{self.url}: cannot open: {exc}") from exc

    def pending_bytes(self) -> int:
        """Size of the next datagram waiting in the socket (0: none), without reading it."""
        sock = self.transport.get_extra_info("socket") if self.transport is not None else None
        if sock is None:
            return 0
        try:
            return struct.unpack("i", fcntl.ioctl(sock.fileno(), termios.FIONREAD, b"\0\0\0\0"))[0]
        except OSError:
            return 0

    def _on_data(self, data: bytes, addr: Any) -> None:
        self.rx_datagrams += 1
        self.last_rx_wall = now = time.monotonic()
        if self.kind == "udpin":
            self.peer = addr
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - robust parsing; a bad datagram is dropped
            msgs = []
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = MAV.HEADER_LEN_V1 + 2
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                continue
            self.telemetry.handle(m, now)
            if self.on_message is not None:
                self.on_message(m)

    def send(self, msg: Any) -> None:
        if self.transport is None or self.peer is None:
            return
        self.transport.sendto(msg.pack(self.mav), None if self.kind == "udpout" else self.peer)
        self.sent += 1

    # ---- message builders (targets the vehicle's sys/comp) -------------------------------
    @property
    def target(self) -> tuple[int, int]:
        t = self.telemetry
        return (t.sysid or 1, t.compid or 1)

    def heartbeat(self) -> None:
        self.send(
            self.mav.heartbeat_encode(
                MAV.MAV_TYPE_ONBOARD_CONTROLLER, MAV.MAV_AUTOPILOT_INVALID, 0, 0, MAV.MAV_STATE_ACTIVE
            )
        )

    def command(self, command: int, *params: float, confirmation: int = 0) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.mav.command_long_encode(*self.target, command, confirmation, *p))

    def param_set(self, name: str, value: float) -> None:
        self.send(self.mav.param_set_encode(*self.target, name.encode(), float(value), MAV.MAV_PARAM_TYPE_REAL32))

    def velocity_setpoint(
        self,
        time_ms: int,
        vn: float,
        ve: float,
        vd: float,
        yaw_rad: float = 0.0,
        accel: Any = None,
        pos: Any = None,
    ) -> None:
        """SET_POSITION_TARGET_LOCAL_NED, frame LOCAL_NED: velocity + yaw (type_mask 0x9C7), or with
        ``accel`` (NED m/s^2) velocity + acceleration feedforward + yaw (type_mask 0x807), or with
        ``pos`` (NED m) and ``accel`` too position + velocity + acceleration + yaw (type_mask 0x800)."""
        a = (0.0, 0.0, 0.0) if accel is None else tuple(float(x) for x in accel)
        x = (0.0, 0.0, 0.0) if pos is None else tuple(float(v) for v in pos)
        mask = VEL_MASK if accel is None else VEL_ACCEL_MASK if pos is None else POS_VEL_ACCEL_MASK
        self.send(
            self.mav.set_position_target_local_ned_encode(
                time_ms & 0xFFFFFFFF,
                *self.target,
                MAV.MAV_FRAME_LOCAL_NED,
                mask,
                *x,
                float(vn),
                float(ve),
                float(vd),
                *a,
                float(yaw_rad),
                0.0,
            )
        )

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
            self.transport = None
