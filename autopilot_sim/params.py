"""Typed configuration for autopilot_sim, and the PX4-named parameter table.

Every value is a frozen dataclass field with a default; ``__post_init__``
validates it and raises :class:`ValueError` naming the field.

Units are in the field names (``_m``, ``_m_s``, ``_s``, ``_hz``...). The
local frame is NED with its origin at the home position: north = x,
east = y, down = z (so altitude above home is ``-z``).

Parameter table
---------------
The vehicle exposes these over the MAVLink PARAM protocol (PX4 names; the
same names are used in the ArduPilot flavour). They are live: a PARAM_SET
changes the vehicle's behaviour at once.

================  =====  =======  ==========================================
name              type   default  meaning
================  =====  =======  ==========================================
MIS_TAKEOFF_ALT   float  2.5      takeoff altitude above home [m] (NaN takeoff)
COM_OF_LOSS_T     float  1.0      offboard setpoint timeout before Hold [s]
COM_FAIL_ACT_T    float  5.0      Hold delay before the failsafe action [s]
COM_OBL_RC_ACT    int32  4        failsafe action after COM_FAIL_ACT_T:
                                  3 Return, 4 Land, 5 Hold (our default: Land)
COM_DISARM_LAND   float  2.0      auto-disarm delay after landing [s] (<=0 off)
COM_DISARM_PRFLT  float  10.0     auto-disarm delay if no takeoff [s] (<=0 off)
RTL_RETURN_ALT    float  30.0     RTL climb altitude above home [m]
MPC_XY_VEL_MAX    float  10.0     horizontal speed limit [m/s]
MPC_Z_VEL_MAX_UP  float  3.0      climb speed limit [m/s]
MPC_Z_VEL_MAX_DN  float  1.5      descent speed limit [m/s]
MPC_TKO_SPEED     float  1.5      takeoff climb speed [m/s]
MPC_LAND_SPEED    float  0.7      landing descent speed [m/s]
BAT_LOW_THR       float  0.15     low battery warning threshold [fraction]
BAT_CRIT_THR      float  0.07     critical battery threshold [fraction]
GF_ACTION         int32  2        geofence action: 0 none, 1 warn, 2 Hold
GF_MAX_VER_DIST   float  120.0    geofence ceiling above home [m]
MAV_SYS_ID        int32  1+i      system id (read-only)
================  =====  =======  ==========================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

from .link_faults import LinkFaults
from .profiles import PROFILE_NAMES

__all__ = [
    "VehicleConfig",
    "ParamSpec",
    "PARAM_SPECS",
    "PARAM_TYPE_REAL32",
    "PARAM_TYPE_INT32",
    "SimConfig",
    "PX4_STREAM_RATES_HZ",
    "STREAM_NAMES",
    "MAX_STREAM_RATE_HZ",
]

PX4_STREAM_RATES_HZ: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 5.0,
    "SYSTEM_TIME": 1.0,
    "GPS_RAW_INT": 5.0,
    "ATTITUDE": 100.0,
    "LOCAL_POSITION_NED": 30.0,
    "GLOBAL_POSITION_INT": 50.0,
    "VFR_HUD": 4.0,
    "BATTERY_STATUS": 0.5,
    "HOME_POSITION": 0.5,
    "EXTENDED_SYS_STATE": 5.0,
}
"""The periodic streams and their rates on PX4's onboard (offboard API) link [Hz]."""
STREAM_NAMES: tuple[str, ...] = tuple(n for n in PX4_STREAM_RATES_HZ if n != "HEARTBEAT")
"""The streams whose rate can be configured (HEARTBEAT stays at 1 Hz: clients drop a link after 3 s without it)."""
MAX_STREAM_RATE_HZ = 1000.0

PARAM_TYPE_INT32 = 6  # MAV_PARAM_TYPE_INT32
PARAM_TYPE_REAL32 = 9  # MAV_PARAM_TYPE_REAL32


@dataclass(frozen=True)
class ParamSpec:
    """One row of the parameter table."""

    name: str
    config_field: str | None
    param_type: int
    min_value: float
    max_value: float
    read_only: bool = False


PARAM_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("MIS_TAKEOFF_ALT", "mis_takeoff_alt_m", PARAM_TYPE_REAL32, 0.5, 100.0),
    ParamSpec("COM_OF_LOSS_T", "com_of_loss_t_s", PARAM_TYPE_REAL32, 0.1, 60.0),
    ParamSpec("COM_FAIL_ACT_T", "com_fail_act_t_s", PARAM_TYPE_REAL32, 0.0, 60.0),
    ParamSpec("COM_OBL_RC_ACT", "com_obl_rc_act", PARAM_TYPE_INT32, 3, 5),
    ParamSpec("COM_DISARM_LAND", "com_disarm_land_s", PARAM_TYPE_REAL32, -1.0, 60.0),
    ParamSpec("COM_DISARM_PRFLT", "com_disarm_prflt_s", PARAM_TYPE_REAL32, -1.0, 600.0),
    ParamSpec("RTL_RETURN_ALT", "rtl_return_alt_m", PARAM_TYPE_REAL32, 1.0, 500.0),
    ParamSpec("MPC_XY_VEL_MAX", "v_max_m_s", PARAM_TYPE_REAL32, 0.1, 30.0),
    ParamSpec("MPC_Z_VEL_MAX_UP", "v_max_up_m_s", PARAM_TYPE_REAL32, 0.1, 10.0),
    ParamSpec("MPC_Z_VEL_MAX_DN", "v_max_down_m_s", PARAM_TYPE_REAL32, 0.1, 10.0),
    ParamSpec("MPC_TKO_SPEED", "takeoff_speed_m_s", PARAM_TYPE_REAL32, 0.1, 10.0),
    ParamSpec("MPC_LAND_SPEED", "land_speed_m_s", PARAM_TYPE_REAL32, 0.1, 10.0),
    ParamSpec("BAT_LOW_THR", "battery_low_fraction", PARAM_TYPE_REAL32, 0.0, 0.5),
    ParamSpec("BAT_CRIT_THR", "battery_critical_fraction", PARAM_TYPE_REAL32, 0.0, 0.5),
    ParamSpec("GF_ACTION", "geofence_action", PARAM_TYPE_INT32, 0, 2),
    ParamSpec("GF_MAX_VER_DIST", "geofence_alt_max_m", PARAM_TYPE_REAL32, 1.0, 10000.0),
    ParamSpec("MAV_SYS_ID", None, PARAM_TYPE_INT32, 1, 255, read_only=True),
)


def _check(cond: bool, name: str, msg: str) -> None:
    if not cond:
        raise ValueError(f"{name}: {msg}")


def _finite(name: str, value: float) -> None:
    _check(isinstance(value, (int, float)) and not isinstance(value, bool), name, f"must be a number, got {value!r}")
    _check(math.isfinite(value), name, f"must be finite, got {value!r}")


def check_stream_rates(rates, name: str = "stream_rates_hz") -> tuple[tuple[str, float], ...]:
    """Validate stream rates (a mapping or ``(name, hz)`` pairs) into sorted ``(name, hz)`` pairs.

    Raises :class:`ValueError` naming the bad entry: an unknown message name, HEARTBEAT, a rate that is
    not a number, or one outside 0 < hz <= 1000 (0 turns the stream off)."""
    items = list(rates.items()) if hasattr(rates, "items") else list(rates)
    out: dict[str, float] = {}
    for item in items:
        _check(
            isinstance(item, (tuple, list)) and len(item) == 2, name, f"must be (MESSAGE_NAME, hz) pairs, got {item!r}"
        )
        msg, hz = item
        if msg == "HEARTBEAT":
            raise ValueError(f"{name}: HEARTBEAT is fixed at 1 Hz (clients drop the link after 3 s without it)")
        _check(
            isinstance(msg, str) and msg in STREAM_NAMES,
            name,
            f"unknown stream {msg!r} (known: {', '.join(STREAM_NAMES)})",
        )
        _check(
            isinstance(hz, (int, float)) and not isinstance(hz, bool) and math.isfinite(hz),
            f"{name}.{msg}",
            f"must be a number of Hz, got {hz!r}",
        )
        _check(
            0 <= hz <= MAX_STREAM_RATE_HZ,
            f"{name}.{msg}",
            f"must be in 0 < hz <= {MAX_STREAM_RATE_HZ:g}, or 0 to turn the stream off; got {hz!r}",
        )
        _check(msg not in out, name, f"{msg} given twice")
        out[msg] = float(hz)
    return tuple(sorted(out.items()))


@dataclass(frozen=True)
class VehicleConfig:
    """Configuration of one simulated vehicle (shared by all vehicles of a sim)."""

    flavour: str = "px4"
    """Wire flavour: ``"px4"`` (autopilot MAV_AUTOPILOT_PX4) or ``"ardupilot"`` (ArduCopter)."""
    vehicle_profile: str = "ideal"
    """How the vehicle flies a velocity setpoint and what it reports (:mod:`autopilot_sim.profiles`):
    ``"ideal"``, the first-order point mass below with the true state as telemetry; ``"px4"``, PX4's
    offboard velocity PID with acceleration feedforward and PX4's default gains and limits, and an
    EKF2-like noisy, delayed local-position estimate (tau_v_s and accel_max_m_s2 then unused);
    ``"ardupilot"``, ArduCopter's jerk-limited shaper before its velocity PID, with the same estimate."""
    estimate_seed: int = 0
    """Seed of the estimate's errors (profiles px4, ardupilot); vehicle i draws from (seed, system id)."""
    physics_rate_hz: float = 100.0
    """Physics and telemetry scheduling rate [Hz]; the fastest stream cannot exceed it."""
    tau_v_s: float = 0.3
    """Time constant of the first-order velocity tracking [s] (profile ideal)."""
    accel_max_m_s2: float = 5.0
    """Acceleration limit (norm, 3-D) [m/s^2] (profile ideal; also the position hold's braking)."""
    v_max_m_s: float = 10.0
    """Horizontal speed limit [m/s] (param MPC_XY_VEL_MAX)."""
    v_max_up_m_s: float = 3.0
    """Climb speed limit [m/s]."""
    v_max_down_m_s: float = 1.5
    """Descent speed limit [m/s]."""
    takeoff_speed_m_s: float = 1.5
    """Takeoff climb speed [m/s]."""
    land_speed_m_s: float = 0.7
    """Landing descent speed [m/s]."""
    position_gain_1_s: float = 1.0
    """P gain of the position controller (velocity per metre of error) [1/s]."""
    yaw_rate_max_rad_s: float = math.radians(120.0)
    """Yaw rate limit [rad/s]."""
    mis_takeoff_alt_m: float = 2.5
    com_of_loss_t_s: float = 1.0
    com_fail_act_t_s: float = 5.0
    com_obl_rc_act: int = 4
    com_disarm_land_s: float = 2.0
    com_disarm_prflt_s: float = 10.0
    rtl_return_alt_m: float = 30.0
    home_lat_deg: float = 47.397742
    """Home latitude [deg] (PX4 SITL default, Zurich)."""
    home_lon_deg: float = 8.545594
    """Home longitude [deg]."""
    home_alt_m: float = 488.0
    """Home altitude AMSL [m]."""
    geofence_north_m: tuple[float, float] = (-60.0, 60.0)
    """Geofence box, north extent in local NED [m] (area +-50 m plus a 10 m margin)."""
    geofence_east_m: tuple[float, float] = (-60.0, 60.0)
    """Geofence box, east extent in local NED [m]."""
    geofence_alt_max_m: float = 120.0
    """Geofence ceiling above home [m]."""
    geofence_action: int = 2
    """0 none, 1 warn (STATUSTEXT only), 2 Hold + STATUSTEXT."""
    battery_capacity_mah: float = 5000.0
    battery_cells: int = 4
    battery_cell_full_v: float = 4.2
    battery_cell_empty_v: float = 3.5
    battery_current_idle_a: float = 0.5
    """Current when armed on the ground [A]."""
    battery_current_hover_a: float = 15.0
    """Current when flying, at zero speed [A]."""
    battery_current_per_m_s_a: float = 0.5
    """Extra current per m/s of speed [A]."""
    battery_low_fraction: float = 0.15
    battery_critical_fraction: float = 0.07
    offboard_min_rate_hz: float = 2.0
    """PX4 offboard entry: the setpoint stream must exceed this rate..."""
    offboard_min_duration_s: float = 1.0
    """...for more than this long."""
    guided_velocity_timeout_s: float = 3.0
    """ArduCopter GUIDED: a velocity target older than this is zeroed."""
    setpoint_speed_absurd_m_s: float = 100.0
    """Velocity setpoints faster than this are rejected (slower ones are clipped to v_max)."""
    setpoint_accel_absurd_m_s2: float = 100.0
    """Setpoints whose acceleration feedforward exceeds this are rejected."""
    setpoint_range_absurd_m: float = 10000.0
    """Position setpoints farther than this from home are rejected."""
    command_flood_per_s: int = 50
    """More commands than this within 1 s (sim) from one source are rejected."""
    command_resend_window_s: float = 1.0
    """An identical command within this window is a resend: same ack, no second action."""
    statustext_min_interval_s: float = 1.0
    """The same STATUSTEXT is not repeated more often than this (sim time)."""
    stream_rates_hz: tuple[tuple[str, float], ...] = ()
    """Rates that replace PX4's defaults at boot, as ``(MESSAGE_NAME, hz)`` pairs (a mapping is accepted
    and stored as sorted pairs); 0 Hz turns a stream off. Names: :data:`STREAM_NAMES`; 0 < hz <= 1000.
    A client's SET_MESSAGE_INTERVAL still changes a rate at run time (0 restores this one)."""

    def __post_init__(self) -> None:
        _check(self.flavour in ("px4", "ardupilot"), "flavour", f"must be 'px4' or 'ardupilot', got {self.flavour!r}")
        _check(
            self.vehicle_profile in PROFILE_NAMES,
            "vehicle_profile",
            f"must be one of {', '.join(PROFILE_NAMES)}, got {self.vehicle_profile!r}",
        )
        _check(
            isinstance(self.estimate_seed, int)
            and not isinstance(self.estimate_seed, bool)
            and self.estimate_seed >= 0,
            "estimate_seed",
            f"must be an integer >= 0, got {self.estimate_seed!r}",
        )
        object.__setattr__(self, "stream_rates_hz", check_stream_rates(self.stream_rates_hz))
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("flavour", "stream_rates_hz", "vehicle_profile", "estimate_seed"):
                continue
            if isinstance(v, tuple):
                _check(len(v) == 2, f.name, f"must be a (min, max) pair, got {v!r}")
                for x in v:
                    _finite(f.name, x)
                _check(v[0] < v[1], f.name, f"min must be < max, got {v!r}")
            else:
                _finite(f.name, v)
        positive = (
            "physics_rate_hz",
            "tau_v_s",
            "accel_max_m_s2",
            "v_max_m_s",
            "v_max_up_m_s",
            "v_max_down_m_s",
            "takeoff_speed_m_s",
            "land_speed_m_s",
            "position_gain_1_s",
            "yaw_rate_max_rad_s",
            "battery_capacity_mah",
            "battery_cell_full_v",
            "battery_cell_empty_v",
            "offboard_min_rate_hz",
            "guided_velocity_timeout_s",
            "setpoint_speed_absurd_m_s",
            "setpoint_range_absurd_m",
            "setpoint_accel_absurd_m_s2",
            "command_resend_window_s",
            "geofence_alt_max_m",
        )
        for name in positive:
            _check(getattr(self, name) > 0, name, f"must be > 0, got {getattr(self, name)!r}")
        _check(self.physics_rate_hz <= 1000, "physics_rate_hz", "must be <= 1000 Hz")
        _check(-90 <= self.home_lat_deg <= 90, "home_lat_deg", f"must be in [-90, 90], got {self.home_lat_deg}")
        _check(-180 <= self.home_lon_deg <= 180, "home_lon_deg", f"must be in [-180, 180], got {self.home_lon_deg}")
        _check(-500 <= self.home_alt_m <= 9000, "home_alt_m", f"must be in [-500, 9000] m, got {self.home_alt_m}")
        _check(
            self.battery_cells >= 1 and int(self.battery_cells) == self.battery_cells,
            "battery_cells",
            "must be a positive integer",
        )
        _check(
            self.battery_cell_full_v > self.battery_cell_empty_v,
            "battery_cell_full_v",
            "must exceed battery_cell_empty_v",
        )
        _check(self.offboard_min_duration_s >= 0, "offboard_min_duration_s", "must be >= 0")
        _check(self.command_flood_per_s >= 1, "command_flood_per_s", "must be >= 1")
        _check(self.statustext_min_interval_s >= 0, "statustext_min_interval_s", "must be >= 0")
        for name in ("battery_current_idle_a", "battery_current_hover_a", "battery_current_per_m_s_a"):
            _check(getattr(self, name) >= 0, name, "must be >= 0")
        for spec in PARAM_SPECS:
            if spec.config_field is None:
                continue
            v = getattr(self, spec.config_field)
            _check(
                spec.min_value <= v <= spec.max_value,
                spec.config_field,
                f"must be in [{spec.min_value}, {spec.max_value}] (param {spec.name}), got {v!r}",
            )
            if spec.param_type == PARAM_TYPE_INT32:
                _check(int(v) == v, spec.config_field, f"must be an integer (param {spec.name}), got {v!r}")
        for name in ("geofence_north_m", "geofence_east_m"):
            lo, hi = getattr(self, name)
            _check(lo < 0 < hi, name, f"must contain the home position (0), got {(lo, hi)!r}")

    def initial_params(self, sysid: int) -> dict[str, float]:
        """The parameter table's initial values for a vehicle with ``sysid``."""
        out: dict[str, float] = {}
        for spec in PARAM_SPECS:
            if spec.config_field is None:
                out[spec.name] = float(sysid)
            else:
                out[spec.name] = float(getattr(self, spec.config_field))
        return out


@dataclass(frozen=True)
class SimConfig:
    """Configuration of a whole simulation (N vehicles in one process)."""

    count: int = 1
    """Number of vehicles; vehicle i has system id 1 + i, component id 1."""
    first_index: int = 0
    """Index of this sim's first vehicle: a sim that holds vehicles a .. a + count - 1 of a larger swarm (one
    process of ``uavlink launch --sim-processes``) gives each its swarm-wide system id, ports and tlog name."""
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    speedup: float = 1.0
    """Free-running sim clock at this multiple of wall time (ignored when lockstep)."""
    lockstep: bool = False
    """Advance one control period only when every live vehicle received a setpoint."""
    control_period_s: float = 0.1
    """Control period [s sim]; made of an integer number of physics ticks."""
    lockstep_guard_s: float = 2.0
    """Lockstep: advance anyway after this much wall time without all setpoints (counted)."""
    lockstep_drop_after: int = 3
    """Lockstep: after this many guard expiries in a row without a setpoint from a vehicle, the barrier stops
    waiting for it (its client died: without this, every later period would wait out the guard); it waits
    for it again from its next setpoint. Counted in ``stats.lockstep_dropped``. 0: wait for ever."""
    lockstep_startup_timeout_s: float = 60.0
    """Lockstep: wait this long (wall) for every vehicle to hear from a client before the first advance."""
    bind_host: str = "127.0.0.1"
    """Address the vehicles listen on."""
    listen_base_port: int = 14580
    """Vehicle i listens on listen_base_port + i (PX4 SITL onboard link)."""
    remote_host: str = "127.0.0.1"
    remote_base_port: int = 14540
    """Vehicle i sends to remote_host:(remote_base_port + i)."""
    reply_to_sender: bool = True
    """Also send to the source address of received packets when it differs from the fixed remote."""
    tlog_dir: str | None = None
    """Write vehicle-<i>.tlog (both directions) into this folder."""
    signing_key: bytes | None = None
    """32-byte MAVLink 2 signing key; with it, unsigned/badly signed input is rejected and output is signed."""
    epoch_unix_s: float | None = None
    """Unix time that sim time 0 maps to (tlog timestamps, signing); None: the wall clock at start()."""
    initial_ned_m: tuple[tuple[float, ...], ...] | None = None
    """Per-vehicle start position in the shared local NED frame [m]: one ``(north_m, east_m)`` or
    ``(north_m, east_m, 0.0)`` per vehicle (they start on the ground; the home position, i.e. the NED
    origin and the geodetic home, is shared). None: every vehicle starts at the origin."""
    link: LinkFaults | None = None
    """Faults of every vehicle's MAVLink link (loss, latency, duplicates, reordering), applied at the
    vehicle's UDP transport in both directions (:mod:`autopilot_sim.link_faults`). None: a perfect link."""

    def __post_init__(self) -> None:
        _check(
            isinstance(self.count, int) and not isinstance(self.count, bool) and 1 <= self.count <= 1000,
            "count",
            f"must be an integer in [1, 1000], got {self.count!r}",
        )
        _check(
            isinstance(self.first_index, int)
            and not isinstance(self.first_index, bool)
            and 0 <= self.first_index
            and self.first_index + self.count <= 1000,
            "first_index",
            f"must be an integer >= 0 with first_index + count <= 1000, got {self.first_index!r}",
        )
        _check(isinstance(self.vehicle, VehicleConfig), "vehicle", "must be a VehicleConfig")
        _check(self.link is None or isinstance(self.link, LinkFaults), "link", "must be a LinkFaults or None")
        _finite("speedup", self.speedup)
        _check(0 < self.speedup <= 1000, "speedup", f"must be in (0, 1000], got {self.speedup!r}")
        _finite("control_period_s", self.control_period_s)
        ticks = self.control_period_s * self.vehicle.physics_rate_hz
        _check(
            self.control_period_s > 0 and abs(ticks - round(ticks)) < 1e-6 and round(ticks) >= 1,
            "control_period_s",
            f"must be a positive whole number of physics ticks (1/{self.vehicle.physics_rate_hz} s), "
            f"got {self.control_period_s!r}",
        )
        _check(
            isinstance(self.lockstep_drop_after, int)
            and not isinstance(self.lockstep_drop_after, bool)
            and self.lockstep_drop_after >= 0,
            "lockstep_drop_after",
            f"must be an integer >= 0, got {self.lockstep_drop_after!r}",
        )
        for name in ("lockstep_guard_s", "lockstep_startup_timeout_s"):
            _finite(name, getattr(self, name))
            _check(getattr(self, name) > 0, name, "must be > 0")
        for name in ("listen_base_port", "remote_base_port"):
            p = getattr(self, name)
            _check(
                isinstance(p, int) and 1 <= p and p + self.count - 1 <= 65535,
                name,
                f"must leave room for {self.count} ports in [1, 65535], got {p!r}",
            )
        self._check_port_overlap()
        if self.signing_key is not None:
            _check(
                isinstance(self.signing_key, (bytes, bytearray)) and len(self.signing_key) == 32,
                "signing_key",
                "must be exactly 32 bytes",
            )
        if self.epoch_unix_s is not None:
            _finite("epoch_unix_s", self.epoch_unix_s)
        if self.initial_ned_m is not None:
            pos = self.initial_ned_m
            _check(
                isinstance(pos, (tuple, list)) and len(pos) == self.count,
                "initial_ned_m",
                f"must hold one position per vehicle ({self.count}), got {pos!r}",
            )
            for i, p in enumerate(pos):
                name = f"initial_ned_m[{i}]"
                _check(
                    isinstance(p, (tuple, list)) and len(p) in (2, 3),
                    name,
                    f"must be (north_m, east_m) or (north_m, east_m, 0.0), got {p!r}",
                )
                for x in p:
                    _finite(name, x)
                if len(p) == 3:
                    _check(p[2] == 0.0, name, f"vehicles start on the ground: down_m must be 0, got {p[2]!r}")

    def _check_port_overlap(self) -> None:
        """The vehicles' listen ports must not be where vehicles send (PX4's 14580 + i is 14540 + (i + 40)):
        vehicle i + 40 would talk to vehicle i's socket, and client i + 40 could not bind its port."""
        n, lb, rb = self.count, self.listen_base_port, self.remote_base_port
        loop = {"127.0.0.1", "localhost"}
        same_host = (
            self.bind_host == self.remote_host
            or self.bind_host in ("0.0.0.0", "")
            or {self.bind_host, self.remote_host} <= loop
        )
        if not same_host or not (lb < rb + n and rb < lb + n):
            return
        j, k = (lb - rb, 0) if lb >= rb else (0, rb - lb)  # vehicle j sends to vehicle k's listen port
        raise ValueError(
            f"remote_host: with {n} vehicles on {self.remote_host}, vehicle {j} would send to port {rb + j}, where "
            f"vehicle {k} listens (vehicles listen on {lb}..{lb + n - 1} and send to {rb}..{rb + n - 1}), and "
            f"no client could bind that port. With more than {abs(lb - rb)} vehicles at PX4's ports, send to "
            f"another loopback address: remote_host '127.0.0.2' (autopilot-sim --remote-host 127.0.0.2; "
            f"client i listens on udpin://127.0.0.2:({rb} + i)), or move a base port so the two ranges "
            f"do not overlap"
        )

    @property
    def ticks_per_period(self) -> int:
        return int(round(self.control_period_s * self.vehicle.physics_rate_hz))

    @property
    def physics_dt_s(self) -> float:
        return 1.0 / self.vehicle.physics_rate_hz


def shard_ranges(count: int, processes: int) -> list[tuple[int, int]]:
    """Contiguous [first, end) ranges of near-equal size, one per process (fewer when count < processes)."""
    if count < 1 or processes < 1:
        raise ValueError(f"need count >= 1 and processes >= 1, got {count} and {processes}")
    k = min(count, processes)
    base, extra = divmod(count, k)
    out, first = [], 0
    for j in range(k):
        n = base + (1 if j < extra else 0)
        out.append((first, first + n))
        first += n
    return out
