"""One simulated autopilot: the modules below wired together. It owns no socket and reads no clock.

Feed it bytes (:meth:`Vehicle.receive_bytes`, the path the UDP layer uses) or parsed pymavlink
messages (:meth:`Vehicle.handle`), and advance it with :meth:`Vehicle.tick`; both take the sim
time ``now_s``. Outgoing MAVLink 2 frames (signed when a key is set) accumulate and are collected
with :meth:`Vehicle.take_output`.

The split follows PX4's modules, each owning its state and readable alone:

=====================  ==========================================================================
:mod:`.commander`      arming, flight modes, navigation, failsafes, battery, geofence, physics
:mod:`.receiver`       bytes -> messages: commands (ACK, resend, flood rules), PARAM protocol,
                       setpoints; counts every dropped frame; says whether a datagram was valid
:mod:`.streams`        periodic telemetry at PX4 onboard-link rates, SET_MESSAGE_INTERVAL
:mod:`.signing`        MAVLink 2 signature check (state changes only after a signature verifies)
:mod:`.outbox`         the encoder all of them write through (sequence numbers, tx counters)
=====================  ==========================================================================

HEARTBEAT at 1 Hz, PX4 or ArduPilot mode encoding; the other rules are in each module's docstring
(design.md#mavlink-and-processes).
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from .commander import FAULT_BITS, LANDED_NAMES, Commander
from .counters import Counters
from .geo import geodetic_to_ned, ned_to_geodetic
from .modes import ModeInfo
from .outbox import Outbox
from .params import VehicleConfig
from .receiver import Receiver
from .signing import SIGNING_EPOCH_UNIX_S, Signing
from .streams import Streams

__all__ = ["Vehicle", "Counters", "VehicleTruth", "ned_to_geodetic", "geodetic_to_ned", "SIGNING_EPOCH_UNIX_S"]

MAV = mavlink


@dataclass(frozen=True)
class VehicleTruth:
    """A snapshot of the simulated (true) state. NED frame, origin at home."""

    sysid: int
    time_s: float
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    yaw_rad: float
    mode: str
    armed: bool
    landed_state: str
    battery_fraction: float
    alive: bool = True


class Vehicle:
    """One simulated autopilot (system id ``1 + index``, component id 1).

    Parameters
    ----------
    index: vehicle index i; sysid = 1 + i.
    config: :class:`VehicleConfig` shared by all vehicles.
    signing_key: 32-byte MAVLink 2 key, or None.
    epoch_unix_s: Unix time of sim time 0 (SYSTEM_TIME, signing timestamps).
    record_received: keep the raw frames of decoded input for :meth:`take_received` (tlog).
    spread_stream_phases: give this vehicle's slow streams a phase of their own (see :mod:`.streams`).
    """

    def __init__(
        self,
        index: int,
        config: VehicleConfig | None = None,
        signing_key: bytes | None = None,
        epoch_unix_s: float = 0.0,
        record_received: bool = False,
        spread_stream_phases: bool = True,
    ) -> None:
        self.config = config = config or VehicleConfig()
        self.index = index
        self.sysid = 1 + index
        self.compid = MAV.MAV_COMP_ID_AUTOPILOT1
        self.flavour = config.flavour
        self.epoch_unix_s = float(epoch_unix_s)
        self.counters = Counters()
        self.alive = True
        self.params = config.initial_params(self.sysid)
        self.outbox = Outbox(self.sysid, self.compid, self.counters, config.statustext_min_interval_s)
        self.signing_key = bytes(signing_key) if signing_key is not None else None
        self.signing = (
            Signing(self.signing_key, self.epoch_unix_s, self.outbox.mav) if self.signing_key is not None else None
        )
        self.commander = Commander(config, self.params, self.counters, self.outbox.statustext)
        self.streams = Streams(self.sysid, config, self.commander, self.outbox, self.epoch_unix_s, spread_stream_phases)
        self.receiver = Receiver(
            self.sysid,
            self.compid,
            config,
            self.params,
            self.counters,
            self.commander,
            self.streams,
            self.outbox,
            self.signing,
            record_received,
        )

    # ------------------------------------------------------------------ public truth
    @property
    def state(self):
        return self.commander.state

    @property
    def time_s(self) -> float:
        return self.commander.time_s

    @property
    def pos_ned_m(self) -> tuple[float, float, float]:
        return self.commander.state.pos_ned_m

    @property
    def vel_ned_m_s(self) -> tuple[float, float, float]:
        return self.commander.state.vel_ned_m_s

    @property
    def armed(self) -> bool:
        return self.commander.armed

    @property
    def mode(self) -> ModeInfo:
        return self.commander.mode

    @property
    def mode_name(self) -> str:
        return self.commander.mode.name

    @property
    def faults(self) -> set:
        return self.commander.faults

    @property
    def landed_state(self) -> int:
        return self.commander.landed_state

    @property
    def landed_state_name(self) -> str:
        return LANDED_NAMES[self.commander.landed_state]

    @property
    def battery_fraction(self) -> float:
        return self.commander.battery_fraction

    @property
    def battery_consumed_mah(self) -> float:
        return self.commander.battery_consumed_mah

    @property
    def _hold(self) -> tuple[float, float, float]:
        """The commander's hold point (tests move it to exercise the geofence)."""
        return self.commander._hold

    @_hold.setter
    def _hold(self, value: tuple[float, float, float]) -> None:
        self.commander._hold = value

    @property
    def heard_client(self) -> bool:
        return self.receiver.heard_client

    @property
    def client_sysid(self) -> int | None:
        return self.receiver.client_sysid

    @property
    def setpoint_seen(self) -> bool:
        """Set on every setpoint addressed to us; the lockstep barrier clears it."""
        return self.receiver.setpoint_seen

    @setpoint_seen.setter
    def setpoint_seen(self, value: bool) -> None:
        self.receiver.setpoint_seen = value

    def truth(self) -> VehicleTruth:
        c = self.commander
        return VehicleTruth(
            self.sysid,
            c.time_s,
            c.state.pos_ned_m,
            c.state.vel_ned_m_s,
            c.state.yaw_rad,
            c.mode.name,
            c.armed,
            LANDED_NAMES[c.landed_state],
            c.battery_fraction,
            self.alive,
        )

    def inject_fault(self, name: str) -> None:
        """Mark a sensor unhealthy ("gyro", "accel", "mag", "gps", "baro"); pre-arm then fails."""
        if name not in FAULT_BITS:
            raise ValueError(f"fault: unknown sensor {name!r}, expected one of {sorted(FAULT_BITS)}")
        self.commander.faults.add(name)

    def clear_faults(self) -> None:
        self.commander.faults.clear()

    # ------------------------------------------------------------------ I/O boundary
    def take_output(self) -> list[bytes]:
        """Return and forget the frames produced since the last call (one MAVLink frame each)."""
        return self.outbox.take()

    def take_received(self) -> list[bytes]:
        """Return and forget the raw frames of decoded input (only with ``record_received``)."""
        return self.receiver.take_received()

    def receive_bytes(self, data: bytes, now_s: float) -> bool:
        """Parse and handle one datagram; True when it held a valid frame for this vehicle."""
        return self.receiver.receive_bytes(data, now_s)

    def handle(self, msg, now_s: float) -> bool:
        """Handle one parsed pymavlink message at sim time ``now_s`` (no signature check: use
        :meth:`receive_bytes` for input from a network)."""
        return self.receiver.handle(msg, now_s)

    def statustext(self, severity: int, text: str, now_s: float | None = None, key: str | None = None) -> None:
        """Send a STATUSTEXT (at most once per ``statustext_min_interval_s`` for the same key)."""
        self.outbox.statustext(severity, text, self.commander.time_s if now_s is None else now_s, key)

    def tick(self, now_s: float) -> None:
        """Advance physics and timers to ``now_s`` and emit the telemetry that is due."""
        self.commander.advance(now_s)
        if self.signing is not None:
            self.signing.advance(now_s)
        self.streams.emit_due(now_s)

    def emit_all_streams(self, now_s: float) -> None:
        """Emit one message of every enabled stream now (lockstep discovery before the first advance)."""
        self.streams.emit_all(now_s)
