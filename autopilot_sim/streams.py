"""Stream senders: the periodic telemetry (PX4's mavlink_main stream list) and one-shot replies.

Reads the commander's state, writes frames into the outbox, owns the stream table (the next due
time and interval of each message id) and nothing else.

Rates, in order of precedence (PX4's own order):

1. a client's MAV_CMD_SET_MESSAGE_INTERVAL at run time (``set_interval``): an interval in us, -1
   turns the stream off, 0 restores the vehicle's configured rate;
2. the configured rates, ``VehicleConfig.stream_rates_hz`` (a mission's ``stream_rates``, or
   ``autopilot-sim --stream-rate NAME=HZ``; 0 Hz: off), like the ``mavlink stream -r`` lines of
   PX4's startup script;
3. PX4's onboard-link defaults (:data:`DEFAULT_RATES_HZ`).

HEARTBEAT stays at 1 Hz. A stream is due at most once per physics tick, so rates above
``physics_rate_hz`` (100 Hz) give one message per tick.

Phases: every vehicle sends each stream on its first tick (t = 0, so clients discover it at once);
vehicle i sends the next message of a stream of interval T at ``frac(i * 0.618...) * T`` (vehicle 0:
at T), then every T, so N vehicles do not all send their 1 Hz and 0.5 Hz messages
in the same tick (independent PX4 instances are not in phase either). HEARTBEAT keeps whole sim
seconds for every vehicle. Lockstep runs (``spread_phases=False``, what :class:`~autopilot_sim.server.AutopilotSim`
passes in lockstep) keep every stream on the same phase for every vehicle: the run is paced by its
clients, not by a tick deadline, and the flight agent's lockstep traces were recorded with that
timing (a spread phase made its Ctrl-C-during-takeoff test end by the launcher's stop). The telemetry is framed
with the pre-built packers of :mod:`autopilot_sim.frames`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from .commander import FAULT_BITS, Commander
from .frames import packer
from .geo import ned_to_geodetic
from .outbox import Outbox
from .params import PX4_STREAM_RATES_HZ, VehicleConfig

__all__ = ["Streams", "ID", "DEFAULT_RATES_HZ", "AUTOPILOT_VERSION_ID"]

MAV = mavlink
GRAVITY_M_S2 = 9.80665
RES_ACCEPTED = MAV.MAV_RESULT_ACCEPTED
RES_DENIED = MAV.MAV_RESULT_DENIED
RES_UNSUPPORTED = MAV.MAV_RESULT_UNSUPPORTED

# SYS_STATUS sensor bits
S_GYRO = MAV.MAV_SYS_STATUS_SENSOR_3D_GYRO
S_ACCEL = MAV.MAV_SYS_STATUS_SENSOR_3D_ACCEL
S_MAG = MAV.MAV_SYS_STATUS_SENSOR_3D_MAG
S_BARO = MAV.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
S_GPS = MAV.MAV_SYS_STATUS_SENSOR_GPS
S_MOTORS = MAV.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
S_AHRS = MAV.MAV_SYS_STATUS_AHRS
S_BATTERY = MAV.MAV_SYS_STATUS_SENSOR_BATTERY
S_PREARM = MAV.MAV_SYS_STATUS_PREARM_CHECK
S_GEOFENCE = MAV.MAV_SYS_STATUS_GEOFENCE
SENSORS_PRESENT = S_GYRO | S_ACCEL | S_MAG | S_BARO | S_GPS | S_MOTORS | S_AHRS | S_BATTERY | S_PREARM

# message ids of the periodic streams, and their default rates [Hz] (PX4 onboard link)
ID = {
    "HEARTBEAT": MAV.MAVLINK_MSG_ID_HEARTBEAT,
    "SYS_STATUS": MAV.MAVLINK_MSG_ID_SYS_STATUS,
    "SYSTEM_TIME": MAV.MAVLINK_MSG_ID_SYSTEM_TIME,
    "GPS_RAW_INT": MAV.MAVLINK_MSG_ID_GPS_RAW_INT,
    "ATTITUDE": MAV.MAVLINK_MSG_ID_ATTITUDE,
    "LOCAL_POSITION_NED": MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "GLOBAL_POSITION_INT": MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "VFR_HUD": MAV.MAVLINK_MSG_ID_VFR_HUD,
    "BATTERY_STATUS": MAV.MAVLINK_MSG_ID_BATTERY_STATUS,
    "HOME_POSITION": MAV.MAVLINK_MSG_ID_HOME_POSITION,
    "EXTENDED_SYS_STATE": MAV.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
}
DEFAULT_RATES_HZ = PX4_STREAM_RATES_HZ
AUTOPILOT_VERSION_ID = MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION
_GOLDEN = 0.6180339887498949
HEARTBEAT_ID = ID["HEARTBEAT"]
_P = {name: packer(name) for name in ID}
P_HEARTBEAT, P_SYS_STATUS, P_SYSTEM_TIME = _P["HEARTBEAT"], _P["SYS_STATUS"], _P["SYSTEM_TIME"]
P_GPS_RAW_INT, P_ATTITUDE, P_LOCAL_POSITION_NED = _P["GPS_RAW_INT"], _P["ATTITUDE"], _P["LOCAL_POSITION_NED"]
P_GLOBAL_POSITION_INT, P_VFR_HUD, P_BATTERY_STATUS = _P["GLOBAL_POSITION_INT"], _P["VFR_HUD"], _P["BATTERY_STATUS"]
P_HOME_POSITION, P_EXTENDED_SYS_STATE = _P["HOME_POSITION"], _P["EXTENDED_SYS_STATE"]


class Streams:
    def __init__(
        self,
        sysid: int,
        config: VehicleConfig,
        commander: Commander,
        outbox: Outbox,
        epoch_unix_s: float,
        spread_phases: bool = True,
    ) -> None:
        self.sysid = sysid
        self.config = config
        self.flavour = config.flavour
        self.c = commander
        self._mav = outbox.mav
        self._send = outbox.send
        self._sendp = outbox.send_packed
        self.epoch_unix_s = epoch_unix_s
        self.fns: dict[int, Callable[[float], None]] = {
            ID["HEARTBEAT"]: self._emit_heartbeat,
            ID["SYS_STATUS"]: self._emit_sys_status,
            ID["SYSTEM_TIME"]: self._emit_system_time,
            ID["GPS_RAW_INT"]: self._emit_gps_raw_int,
            ID["ATTITUDE"]: self._emit_attitude,
            ID["LOCAL_POSITION_NED"]: self._emit_local_position_ned,
            ID["GLOBAL_POSITION_INT"]: self._emit_global_position_int,
            ID["VFR_HUD"]: self._emit_vfr_hud,
            ID["BATTERY_STATUS"]: self._emit_battery_status,
            ID["HOME_POSITION"]: self._emit_home_position,
            ID["EXTENDED_SYS_STATE"]: self._emit_extended_sys_state,
        }
        rates = dict(DEFAULT_RATES_HZ)
        rates.update(config.stream_rates_hz)
        # the configured interval of each stream (None: off); SET_MESSAGE_INTERVAL 0 restores it
        self._default_interval: dict[int, float | None] = {
            ID[k]: (1.0 / hz if hz > 0 else None) for k, hz in rates.items()
        }
        self._phase = ((sysid - 1) * _GOLDEN) % 1.0 if spread_phases else 0.0
        self._first = True
        # stream table: msgid -> [next_due_s, interval_s or None (off)]
        self.table: dict[int, list] = {mid: [0.0, iv] for mid, iv in self._default_interval.items()}
        self._list = list(self.table.items())

    def interval_us(self, mid: int) -> int:
        """MESSAGE_INTERVAL's value: the interval in us, -1 off, 0 not a stream of ours."""
        entry = self.table.get(mid)
        return 0 if entry is None else (-1 if entry[1] is None else int(round(entry[1] * 1e6)))

    def one_shot(self, mid: int) -> Callable[[float], None] | None:
        """The sender of message ``mid`` for MAV_CMD_REQUEST_MESSAGE, or None."""
        return self.fns.get(mid)

    def set_interval(self, p, now_s: float):
        """MAV_CMD_SET_MESSAGE_INTERVAL: (result, statustext reason or None, None)."""
        mid, iv_us = p[0], p[1]
        if not _is_int(mid) or mid < 0:
            return RES_DENIED, "Set interval denied: invalid message id", None
        mid = int(mid)
        if mid not in self.table:
            return RES_UNSUPPORTED, None, None
        if iv_us != iv_us or not math.isfinite(iv_us) or iv_us < -1:
            return RES_DENIED, "Set interval denied: invalid interval", None
        if mid == ID["HEARTBEAT"]:
            return RES_DENIED, "Set interval denied: HEARTBEAT rate is fixed", None
        entry = self.table[mid]
        if iv_us == -1:
            entry[1] = None
        elif iv_us == 0:
            entry[1] = self._default_interval[mid]
        else:
            entry[1] = iv_us * 1e-6
        entry[0] = now_s
        return RES_ACCEPTED, None, None

    def emit_due(self, now_s: float) -> None:
        """Emit every enabled stream whose next message is due at ``now_s``."""
        eps = 1e-9
        fns = self.fns
        for mid, entry in self._list:
            iv = entry[1]
            if iv is None or now_s + eps < entry[0]:
                continue
            fns[mid](now_s)
            nxt = entry[0] + iv
            if nxt + eps < now_s:
                nxt = now_s + iv
            entry[0] = nxt
        if self._first:
            self._first = False
            ph = self._phase
            if ph > 0.0:  # the first messages went out together; spread the next ones over a period
                for mid, entry in self._list:
                    if entry[1] is not None and mid != HEARTBEAT_ID:
                        entry[0] = now_s + ph * entry[1]

    def emit_all(self, now_s: float) -> None:
        """Emit one message of every enabled stream now (lockstep discovery before the first advance)."""
        for mid, entry in self._list:
            if entry[1] is not None:
                self.fns[mid](now_s)

    def _base_mode(self) -> int:
        c = self.c
        bm = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if c.armed:
            bm |= MAV.MAV_MODE_FLAG_SAFETY_ARMED
        beh = c.mode.behaviour
        bm |= MAV.MAV_MODE_FLAG_STABILIZE_ENABLED
        if beh != "hold" or self.flavour == "px4":
            bm |= MAV.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.flavour == "px4" and (c.mode.name.startswith("AUTO") or beh == "offboard"):
            bm |= MAV.MAV_MODE_FLAG_AUTO_ENABLED
        return bm

    def _emit_heartbeat(self, now_s: float) -> None:
        c = self.c
        ap = MAV.MAV_AUTOPILOT_PX4 if self.flavour == "px4" else MAV.MAV_AUTOPILOT_ARDUPILOTMEGA
        if c.battery_level >= 2:
            status = MAV.MAV_STATE_CRITICAL
        elif c.armed:
            status = MAV.MAV_STATE_ACTIVE
        else:
            status = MAV.MAV_STATE_STANDBY
        self._sendp(P_HEARTBEAT, MAV.MAV_TYPE_QUADROTOR, ap, self._base_mode(), c.mode.custom_mode, status, 3)

    def _health(self) -> int:
        c = self.c
        # GEOFENCE health is set unless the fence is enabled and breached (ArduPilot's rule; a client such
        # as MAVProxy reports "fence breach" when the bit is clear, whether or not a fence is present).
        h = (SENSORS_PRESENT & ~S_PREARM) | S_GEOFENCE
        if c.params["GF_ACTION"] != 0 and not c.inside_fence():
            h &= ~S_GEOFENCE
        for f in c.faults:
            h &= ~FAULT_BITS[f]
        if c.battery_level >= 2:
            h &= ~S_BATTERY
        if c.armed or c.prearm_failure() is None:
            h |= S_PREARM
        return h

    def _volts(self) -> float:
        c = self.c
        cfg = self.config
        return cfg.battery_cells * (
            cfg.battery_cell_empty_v + (cfg.battery_cell_full_v - cfg.battery_cell_empty_v) * c.battery_fraction
        )

    def _emit_sys_status(self, now_s: float) -> None:
        c = self.c
        amps = c.amps if c.armed else 0.0
        present = SENSORS_PRESENT | (S_GEOFENCE if c.params["GF_ACTION"] != 0 else 0)
        self._sendp(
            P_SYS_STATUS,
            present,
            present,
            self._health(),
            250,
            int(self._volts() * 1000),
            int(amps * 100),
            int(c.battery_fraction * 100),
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def _emit_system_time(self, now_s: float) -> None:
        self._sendp(P_SYSTEM_TIME, int((self.epoch_unix_s + now_s) * 1e6), int(now_s * 1000) & 0xFFFFFFFF)

    def _geo(self):
        c = self.c
        s, cfg = c.estimate, self.config
        return ned_to_geodetic(s.n_m, s.e_m, s.d_m, cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m)

    def _emit_gps_raw_int(self, now_s: float) -> None:
        c = self.c
        lat, lon, alt = self._geo()
        s = c.estimate
        gs = math.hypot(s.vn_m_s, s.ve_m_s)
        cog = int(math.degrees(math.atan2(s.ve_m_s, s.vn_m_s)) % 360 * 100) if gs > 0.1 else 65535
        fix = 0 if "gps" in c.faults else 3
        self._sendp(
            P_GPS_RAW_INT,
            int(now_s * 1e6),
            fix,
            int(lat * 1e7),
            int(lon * 1e7),
            int(alt * 1000),
            80,
            120,
            int(gs * 100),
            cog,
            12,
        )

    def _emit_attitude(self, now_s: float) -> None:
        c = self.c
        s = c.state
        cy, sy = math.cos(s.yaw_rad), math.sin(s.yaw_rad)
        a_fwd = s.an_m_s2 * cy + s.ae_m_s2 * sy
        a_right = -s.an_m_s2 * sy + s.ae_m_s2 * cy
        pitch = -math.atan2(a_fwd, GRAVITY_M_S2) if c.armed and not s.on_ground else 0.0
        roll = math.atan2(a_right, GRAVITY_M_S2) if c.armed and not s.on_ground else 0.0
        self._sendp(P_ATTITUDE, int(now_s * 1000) & 0xFFFFFFFF, roll, pitch, s.yaw_rad, 0.0, 0.0, s.yaw_rate_rad_s)

    def _emit_local_position_ned(self, now_s: float) -> None:
        c = self.c
        s = c.estimate
        self._sendp(
            P_LOCAL_POSITION_NED, int(now_s * 1000) & 0xFFFFFFFF, s.n_m, s.e_m, s.d_m, s.vn_m_s, s.ve_m_s, s.vd_m_s
        )

    def _emit_global_position_int(self, now_s: float) -> None:
        c = self.c
        lat, lon, alt = self._geo()
        s, hs = c.estimate, c.state
        hdg = int(math.degrees(hs.yaw_rad) % 360 * 100)
        self._sendp(
            P_GLOBAL_POSITION_INT,
            int(now_s * 1000) & 0xFFFFFFFF,
            int(lat * 1e7),
            int(lon * 1e7),
            int(alt * 1000),
            int(-s.d_m * 1000),
            int(s.vn_m_s * 100),
            int(s.ve_m_s * 100),
            int(s.vd_m_s * 100),
            hdg,
        )

    def _emit_vfr_hud(self, now_s: float) -> None:
        c = self.c
        s = c.state
        gs = math.hypot(s.vn_m_s, s.ve_m_s)
        thr = 50 if c.armed and not s.on_ground else 0
        self._sendp(
            P_VFR_HUD, gs, gs, int(math.degrees(s.yaw_rad) % 360), thr, self.config.home_alt_m - s.d_m, -s.vd_m_s
        )

    def _emit_battery_status(self, now_s: float) -> None:
        c = self.c
        amps = c.amps if c.armed else 0.0
        volts = [int(self._volts() * 1000)] + [65535] * 9
        frac = c.battery_fraction
        charge = (
            MAV.MAV_BATTERY_CHARGE_STATE_OK,
            MAV.MAV_BATTERY_CHARGE_STATE_LOW,
            MAV.MAV_BATTERY_CHARGE_STATE_CRITICAL,
            MAV.MAV_BATTERY_CHARGE_STATE_EMERGENCY,
        )[c.battery_level]
        remaining_s = int(frac * self.config.battery_capacity_mah * 3.6 / amps) if amps > 0.1 else 0
        self._sendp(
            P_BATTERY_STATUS,
            0,
            MAV.MAV_BATTERY_FUNCTION_ALL,
            MAV.MAV_BATTERY_TYPE_LIPO,
            32767,
            volts,
            int(amps * 100),
            int(c.battery_consumed_mah),
            -1,
            int(frac * 100),
            remaining_s,
            charge,
        )

    def _emit_home_position(self, now_s: float) -> None:
        cfg = self.config
        self._sendp(
            P_HOME_POSITION,
            int(cfg.home_lat_deg * 1e7),
            int(cfg.home_lon_deg * 1e7),
            int(cfg.home_alt_m * 1000),
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            int((self.epoch_unix_s + now_s) * 1e6),
        )

    def _emit_extended_sys_state(self, now_s: float) -> None:
        c = self.c
        self._sendp(P_EXTENDED_SYS_STATE, MAV.MAV_VTOL_STATE_UNDEFINED, c.landed_state)

    def emit_autopilot_version(self) -> None:
        caps = (
            MAV.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
            | MAV.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
            | MAV.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
            | MAV.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
            | MAV.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        )
        if self.flavour == "px4":
            caps |= MAV.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            version = (1 << 24) | (14 << 16) | (0 << 8) | 255  # v1.14.0 official
        else:
            caps |= MAV.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
            version = (4 << 24) | (5 << 16) | (0 << 8) | 255
        self._send(
            self._mav.autopilot_version_encode(
                caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x5A170000 + self.sysid
            )
        )


def _is_int(x: float) -> bool:
    return x == x and math.isfinite(x) and float(x).is_integer()
