"""``uavlink fuzz``: hostile inputs to the vehicles, the mesh and the radio during a lockstep flight.

Two lockstep flights of the same mission and seed: a clean one, then one during which a hostile
process on the same machine sends

* malformed MAVLink frames to every vehicle's port (:func:`fuzz_inputs.vehicle_frames`: each one
  checked in advance to be dropped by the same parser, so its counters are known), and
* hostile datagrams to the radio and to every agent's mesh port: garbage, forged control
  messages (plain unsealed JSON, or sealed with a wrong key), genuine messages with a
  corrupted tag, and genuine traffic captured on the loopback interface and then replayed to its
  receiver or relayed to another one (agent-to-radio datagrams sent straight to agents: the SNR
  bypass), some sent from spoofed agent addresses (a raw socket writes the source port).

Capturing and spoofing need CAP_NET_RAW (root); without it those kinds are skipped and say so.

Then it checks that every input was counted (the counters of the fuzzed run minus the clean run's
equal what was sent, kind by kind, and the kernel dropped none), that nothing moved a vehicle or
changed a decision (the world's per-period vehicle states and every agent decision equal the
clean run's), that ``uavlink replay`` of the fuzzed run is exact, and that no telemetry was sent to
the fuzzer's socket. Exit 0 when every check holds, 1 otherwise, 2 for bad arguments.
"""

from __future__ import annotations

import collections
import json
import random
import socket
import struct
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from uavlink.flight.mission.model import DEFAULT_MISSION, MISSIONS_DIR, load_mission
from uavlink.flight.protocol.control import CONTROL_MAGIC, ControlError, decode_tick
from uavlink.flight.protocol.control import HEADER as CONTROL_HEADER
from uavlink.flight.protocol.control import VERSION_TICK as CONTROL_VERSION_TICK
from uavlink.flight.protocol.mesh import MAGIC, mission_id_of
from uavlink.flight.protocol.ports import port_layout
from uavlink.flight.tools.fuzz_inputs import (
    AGENT_KINDS,
    RADIO_KINDS,
    corrupt_tag,
    forged_control,
    garbage,
    vehicle_frames,
)
from uavlink.flight.tools.fuzz_verdict import format_table, judge


@dataclass(frozen=True)
class FuzzConfig:
    mission: str = str(DEFAULT_MISSION)
    """Mission file or bundled name."""
    duration_s: float = 40.0
    """Mission time of both flights (the fuzz runs during the mission phase)."""
    vehicle_frames: int = 100_000
    """Malformed frames to the vehicles (one per datagram), spread evenly over them."""
    mesh_datagrams: int = 10_000
    """Hostile datagrams to the radio and the agents, spread over the kinds."""
    seed: int = 0
    """Seed of the fuzz inputs (the flights use the mission's own seed)."""
    out: str = "runs/fuzz"
    port_base: int = 36000
    checkpoint: str | None = None
    raw_sockets: bool = True
    """Capture and spoof with raw sockets when the process may (CAP_NET_RAW); False: never."""

    def __post_init__(self) -> None:
        for name in ("vehicle_frames", "mesh_datagrams"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0")
        if self.duration_s <= 0:
            raise ValueError("duration_s: must be > 0")


# ---------------------------------------------------------------------- raw sockets (capture, spoofing)
def _raw_available() -> bool:
    try:
        socket.socket(socket.AF_PACKET, socket.SOCK_DGRAM, socket.htons(0x0800)).close()
        socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW).close()
        return True
    except (OSError, AttributeError):
        return False


def _udp_packet(src_port: int, dst_port: int, payload: bytes) -> bytes:
    """An IPv4/UDP packet from 127.0.0.1:src_port (UDP checksum 0: allowed on IPv4; the kernel fills
    the IP checksum and id)."""
    udp = struct.pack(">HHHH", src_port, dst_port, 8 + len(payload), 0) + payload
    lo = socket.inet_aton("127.0.0.1")
    return struct.pack(">BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), 0, 0, 64, 17, 0, lo, lo) + udp


def _udp_queues(ports: set[int]) -> dict[int, tuple[int, int]]:
    """port -> (rx_queue bytes, kernel drops) of the UDP sockets bound to those ports (/proc/net/udp)."""
    out: dict[int, tuple[int, int]] = {}
    try:
        with open("/proc/net/udp") as f:
            next(f)
            for line in f:
                p = line.split()
                port = int(p[1].split(":")[1], 16)
                if port in ports:
                    rx = int(p[4].split(":")[1], 16)
                    out[port] = (rx, int(p[12]))
    except (OSError, ValueError, IndexError, StopIteration):
        pass
    return out


# ---------------------------------------------------------------------- the hostile process
class Fuzzer:
    """Captures genuine mesh traffic and injects the hostile inputs while the flight runs (threads)."""

    def __init__(self, cfg: FuzzConfig, num_uavs: int, mission_id: int) -> None:
        self.cfg = cfg
        self.m = num_uavs
        self.mission_id = mission_id
        self.ports = port_layout(cfg.port_base)
        self.mesh_ports = {self.ports.mesh + i: i for i in range(num_uavs)}
        self.vehicle_ports = [self.ports.mav_listen + i for i in range(num_uavs)]
        self.raw = cfg.raw_sockets and _raw_available()
        self.frames = vehicle_frames(cfg.vehicle_frames, num_uavs, cfg.seed)
        self.rng = random.Random(cfg.seed + 1)
        kinds = {**RADIO_KINDS, **AGENT_KINDS}
        self.kinds = [k for k, (_, raw) in kinds.items() if self.raw or not raw]
        self.skipped = [k for k in kinds if k not in self.kinds]
        self.sent: dict[str, int] = collections.Counter()
        self.vehicle_sent = 0
        self.uplinks: collections.deque = collections.deque(maxlen=512)  # (sender, bytes)
        self.deliveries: collections.deque = collections.deque(maxlen=512)  # (receiver, bytes)
        self.controls: collections.deque = collections.deque(maxlen=512)  # (receiver, bytes)
        self.phase = ""
        self.stop = threading.Event()
        self.started = threading.Event()
        self.error: BaseException | None = None
        self.window_wall_s = 0.0
        self.kernel_drops: dict[int, int] = {}
        self.telemetry_to_fuzzer = 0
        self._injected: set = set()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self._sock.setblocking(False)
        self._raw_sock = socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW) if self.raw else None
        self._threads = [threading.Thread(target=self._guard, args=(self._inject,), daemon=True)]
        if self.raw:
            self._cap = socket.socket(socket.AF_PACKET, socket.SOCK_DGRAM, socket.htons(0x0800))
            self._cap.bind(("lo", 0))
            self._cap.settimeout(0.1)
            self._threads.append(threading.Thread(target=self._guard, args=(self._capture,), daemon=True))

    def start(self) -> None:
        for t in self._threads:
            t.start()

    def finish(self) -> None:
        self.stop.set()
        for t in self._threads:
            t.join(30.0)
        while True:
            try:
                self._sock.recv(65535)
                self.telemetry_to_fuzzer += 1
            except (BlockingIOError, OSError):
                break
        self._sock.close()

    def _guard(self, fn: Any) -> None:
        try:
            fn()
        except BaseException as exc:  # noqa: BLE001 - reported by run_fuzz
            self.error = exc
            self.stop.set()

    # -------------------------------------------------------------- capture (the genuine traffic)
    def _capture(self) -> None:
        host_port = self.ports.host
        while not self.stop.is_set():
            try:
                pkt, addr = self._cap.recvfrom(65535)
            except TimeoutError:
                continue
            if addr[2] != 0 or len(pkt) < 28 or pkt[9] != 17:  # PACKET_HOST, UDP
                continue
            ihl = (pkt[0] & 0x0F) * 4
            sport, dport, ulen = struct.unpack_from(">HHH", pkt, ihl)
            payload = pkt[ihl + 8 : ihl + ulen]
            if hash(payload) in self._injected:
                continue
            if dport == host_port and sport in self.mesh_ports and payload[:4] == MAGIC:
                self.uplinks.append((self.mesh_ports[sport], payload))
            elif dport in self.mesh_ports and sport == host_port:
                j = self.mesh_ports[dport]
                if payload[:4] == MAGIC:
                    self.deliveries.append((j, payload))
                elif payload[:4] == CONTROL_MAGIC:
                    self.controls.append((j, payload))
                    if len(payload) > 4 and payload[4] == CONTROL_VERSION_TICK:
                        self._note_phase(payload)

    def _note_phase(self, payload: bytes) -> None:
        # The control body is authenticated, not encrypted: a bystander reads the phase, as we do here.
        try:
            self.phase = decode_tick(payload[CONTROL_HEADER.size : -16]).get("phase", self.phase)
        except ControlError:
            pass

    # -------------------------------------------------------------- injection
    def _send(self, kind: str, port: int, data: bytes, spoof_from: int | None = None) -> None:
        self._injected.add(hash(data))
        if spoof_from is None:
            self._sock.sendto(data, ("127.0.0.1", port))
        else:
            self._raw_sock.sendto(_udp_packet(spoof_from, port, data), ("127.0.0.1", 0))
        self.sent[kind] += 1

    def _mesh_one(self, kind: str) -> bool:
        """Send one datagram of ``kind``; False when there is no captured traffic for it yet."""
        r, m, mid = self.rng, self.m, self.mission_id
        host, mesh = self.ports.host, self.ports.mesh
        i = r.randrange(m)
        if kind == "radio: garbage from a stray socket":
            self._send(kind, host, garbage(r))
        elif kind == "radio: garbage, spoofed agent source":
            self._send(kind, host, garbage(r), spoof_from=mesh + i)
        elif kind == "agent: garbage ('{' non-JSON, random)":
            self._send(kind, mesh + i, garbage(r))
        elif kind in ("agent: forged control, plain JSON", "agent: forged control, wrong key"):
            want = "plain" if kind.endswith("JSON") else "sealed"
            how, data = forged_control(r, mid, i)
            while how != want:
                how, data = forged_control(r, mid, i)
            self._send(kind, mesh + i, data)
        elif kind.startswith("radio:"):
            if not self.uplinks:
                return False
            s, data = r.choice(self.uplinks)
            if kind == "radio: forged tag, spoofed agent source":
                self._send(kind, host, corrupt_tag(r, data), spoof_from=mesh + s)
            elif kind == "radio: another agent's message, spoofed source":
                self._send(kind, host, data, spoof_from=mesh + (s + 1 + r.randrange(m - 1)) % m)
            else:
                self._send(kind, host, data, spoof_from=mesh + s)
        elif kind == "agent: relayed agent-to-radio datagram":
            if not self.uplinks:
                return False
            s, data = r.choice(self.uplinks)
            self._send(kind, mesh + (s + 1 + r.randrange(m - 1)) % m, data)
        elif kind in (
            "agent: forged mesh message (bad tag)",
            "agent: relayed radio delivery (other receiver)",
            "agent: replayed radio delivery",
        ):
            if not self.deliveries:
                return False
            j, data = r.choice(self.deliveries)
            if kind == "agent: forged mesh message (bad tag)":
                self._send(kind, mesh + j, corrupt_tag(r, data))
            elif kind == "agent: replayed radio delivery":
                self._send(kind, mesh + j, data)
            else:
                self._send(kind, mesh + (j + 1 + r.randrange(m - 1)) % m, data)
        else:  # control: relayed / replayed
            if not self.controls:
                return False
            j, data = r.choice(self.controls)
            to = j if kind == "agent: replayed control" else (j + 1 + r.randrange(m - 1)) % m
            self._send(kind, mesh + to, data)
        return True

    def _inject(self) -> None:
        cfg = self.cfg
        deadline = time.monotonic() + 600.0
        mesh = set(self.mesh_ports)
        while not self.stop.is_set():
            if time.monotonic() > deadline:
                raise RuntimeError("the flight never reached the mission phase")
            if self.raw and self.phase == "mission":  # agents are up once the mission runs
                break
            if not self.raw and len(_udp_queues(mesh)) == len(mesh):
                # No capture, so no phase: start once every agent's mesh socket is bound (the startup takes
                # seconds more, and the inputs below need no captured traffic).
                time.sleep(0.5)
                break
            time.sleep(0.01)
        self.started.set()
        t0 = time.monotonic()
        watch = set(self.vehicle_ports) | set(self.mesh_ports) | {self.ports.host}
        frames = self.frames.datagrams
        vi = 0
        mesh_quota = cfg.mesh_datagrams
        # spread the mesh datagrams evenly over the kinds, the vehicle frames over the same window
        per_kind = (
            {
                k: mesh_quota // len(self.kinds) + (1 if n < mesh_quota % len(self.kinds) else 0)
                for n, k in enumerate(self.kinds)
            }
            if self.kinds
            else {}
        )
        batch = 200
        while not self.stop.is_set() and self.phase != "done":
            q = _udp_queues(watch)
            if any(rx > 128 * 1024 for rx, _ in q.values()):
                time.sleep(0.002)  # let the receivers drain: a kernel drop would be an uncounted input
                continue
            for _ in range(batch):
                if vi >= len(frames):
                    break
                i, _kind, data, _delta = frames[vi]
                self._sock.sendto(data, ("127.0.0.1", self.vehicle_ports[i]))
                vi += 1
            left = [k for k in self.kinds if self.sent[k] < per_kind[k]]
            for _ in range(max(1, batch // 10)):
                if not left:
                    break
                k = left[self.rng.randrange(len(left))]
                if not self._mesh_one(k) and all(not self._mesh_one(x) for x in left if x != k):
                    break
                left = [k for k in self.kinds if self.sent[k] < per_kind[k]]
            self.vehicle_sent = vi
            if vi >= len(frames) and not left:
                break
            time.sleep(0.001)
        self.window_wall_s = time.monotonic() - t0
        # wait for the receivers to take everything in, then read the kernel's drop counters
        end = time.monotonic() + 5.0
        while time.monotonic() < end and any(rx for rx, _ in _udp_queues(watch).values()):
            time.sleep(0.01)
        self.kernel_drops = {p: d for p, (_, d) in _udp_queues(watch).items()}


# ---------------------------------------------------------------------- the checks
def run_fuzz(cfg: FuzzConfig) -> dict[str, Any]:
    from uavlink.flight.launch.launch import launch

    mpath = Path(cfg.mission)
    if not mpath.exists() and (MISSIONS_DIR / f"{cfg.mission}.toml").exists():
        mpath = MISSIONS_DIR / f"{cfg.mission}.toml"
    mission = load_mission(mpath)
    m = mission.num_uavs
    out = Path(cfg.out)
    common = dict(
        lockstep=True, duration_s=cfg.duration_s, port_base=cfg.port_base, checkpoint=cfg.checkpoint, quiet=True
    )
    res: dict[str, Any] = {
        "mission": mission.name,
        "seed": mission.seed,
        "fuzz_seed": cfg.seed,
        "duration_s": cfg.duration_s,
    }
    rc_clean = launch(mpath, out=out / "clean", **common)
    fz = Fuzzer(cfg, m, mission_id_of(mission.name, mission.seed))
    fz.start()
    try:
        rc_fuzz = launch(mpath, out=out / "fuzzed", **common)
    finally:
        fz.finish()
    res.update(
        {
            "rc_clean": rc_clean,
            "rc_fuzzed": rc_fuzz,
            "raw_sockets": fz.raw,
            "skipped_kinds": fz.skipped,
            "fuzz_window_wall_s": round(fz.window_wall_s, 2),
            "fuzzer_error": repr(fz.error) if fz.error else None,
        }
    )
    if rc_clean != 0 or rc_fuzz != 0 or not (out / "fuzzed" / "host.json").exists():
        res["ok"] = False
        return res
    return judge(cfg, fz, out, m, res)


def register(sub: Any) -> None:
    p = sub.add_parser("fuzz", help="hostile inputs to vehicles, mesh and radio during a lockstep flight")
    d = FuzzConfig()
    p.add_argument("mission", nargs="?", default=d.mission, help="mission TOML or bundled name (default relay_5x10)")
    p.add_argument("--duration", type=float, default=d.duration_s, help="mission time of each flight, s")
    p.add_argument("--vehicle-frames", type=int, default=d.vehicle_frames)
    p.add_argument("--mesh-datagrams", type=int, default=d.mesh_datagrams)
    p.add_argument("--seed", type=int, default=d.seed, help="seed of the fuzz inputs")
    p.add_argument("--out", default=d.out, help="the two flights go to OUT/clean and OUT/fuzzed")
    p.add_argument("--port-base", type=int, default=d.port_base)
    p.add_argument("--checkpoint", default=None)
    p.add_argument("--json", action="store_true", help="one JSON object on stdout, nothing else")

    def run(a: Any) -> int:
        try:
            cfg = FuzzConfig(
                a.mission, a.duration, a.vehicle_frames, a.mesh_datagrams, a.seed, a.out, a.port_base, a.checkpoint
            )
        except ValueError as exc:
            print(f"uavlink fuzz: {exc}", file=sys.stderr)
            return 2
        r = run_fuzz(cfg)
        if a.json:
            print(json.dumps(r))
        else:
            print(format_table(r))
        return 0 if r.get("ok") else 1

    p.set_defaults(func=run)
