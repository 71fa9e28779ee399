"""Mission files: a validated TOML schema (missions/*.toml).

A mission names the world (M, N, comm, obs, seed, altitude), the policy
checkpoint, channel and vehicle overrides, mesh options and scripted
events. Every section is a frozen dataclass; loading rejects unknown keys
and bad values with :class:`MissionError`, whose message names the
offending key (``mesh.extra_loss``, ``events[2].uav``...).

Example::

    name = "relay_5x10"
    num_uavs = 5
    num_nodes = 10
    comm = "rc"           # "rc" (SNR graph) or "uc" (complete graph)
    obs = "po"            # "po" (nodes within r_s) or "fo" (all nodes)
    # obs_profile = "paper"  # optional: "paper" or "sensed"; default the actor file's, and a mismatch is an error
    seed = 0
    altitude_m = 20.0
    duration_s = 20.0     # mission time after step 0 (sim seconds)
    checkpoint = "../results/ours_5x10_rc_po_actor.pt"   # relative to this file

    [channel]             # uavlink.world.ChannelParams overrides
    tau_db = 10.0
    [world]               # other uavlink.world.WorldParams overrides
    coverage_radius_m = 12.0
    stream_rates = { LOCAL_POSITION_NED = 10, ATTITUDE = 0 }   # Hz; 0 off; default PX4's
    [vehicle]             # autopilot_sim vehicle settings
    tau_v_s = 0.01
    vehicle_profile = "ideal"   # "ideal" | "px4" | "ardupilot"
    [agent]
    setpoint_rule = "auto"      # "auto" | "rebase" | "reference" | "trajectory"
    [mesh]
    extra_loss = 0.0
    [link]                # MAVLink link faults, at the vehicles' UDP transport, both ways
    loss = 0.2            # fraction dropped each way (loss_up / loss_down override one way)
    latency_ms = 100.0    # one-way delay, sim time
    jitter_ms = 30.0      # delay uniform in latency_ms +- jitter_ms
    [[events]]
    t_s = 8.0             # mission time (seconds after step 0)
    action = "kill_agent" # kill_agent | kill_vehicle | set_extra_loss | set_link_loss | move_nodes
    uav = 2
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomllib

from autopilot_sim.params import MAX_STREAM_RATE_HZ, PX4_STREAM_RATES_HZ, STREAM_NAMES
from autopilot_sim.profiles import PROFILE_NAMES as VEHICLE_PROFILES
from uavlink.flight.mission.link import LinkSettings
from uavlink.world.params import COMM_MODES, OBS_MODES, OBS_PROFILES, ChannelParams, WorldParams

EVENT_ACTIONS = ("kill_agent", "kill_vehicle", "set_extra_loss", "set_link_loss", "move_nodes")


def _missions_dir() -> Path:
    """The bundled missions: the package ``uavlink.missions`` (the repository's missions/ folder, mapped
    by pyproject.toml, so editable and wheel installs both find it); a checkout that is not installed
    falls back to the folder itself."""
    try:
        import uavlink.missions as bundled
    except ImportError:
        return Path(__file__).resolve().parents[2] / "missions"
    return Path(bundled.__file__).resolve().parent


#: where the shipped missions live
MISSIONS_DIR = _missions_dir()
MAX_UAVS = 254
"""Vehicle i has MAVLink system id 1 + i; 255 is left to the ground station."""
DEFAULT_MISSION = MISSIONS_DIR / "relay_5x10.toml"


class MissionError(ValueError):
    """A mission file is invalid. ``key`` is the dotted path of the offending key."""

    def __init__(self, key: str, message: str) -> None:
        self.key = key
        super().__init__(f"mission key '{key}': {message}")


def _num(
    key: str, v: Any, *, lo: float | None = None, hi: float | None = None, lo_open: bool = False, integer: bool = False
) -> Any:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise MissionError(key, f"must be a number, got {v!r}")
    if integer and not isinstance(v, int):
        raise MissionError(key, f"must be an integer, got {v!r}")
    if not math.isfinite(v):
        raise MissionError(key, f"must be finite, got {v!r}")
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise MissionError(key, f"must be {'>' if lo_open else '>='} {lo}, got {v!r}")
    if hi is not None and v > hi:
        raise MissionError(key, f"must be <= {hi}, got {v!r}")
    return v


def _check_keys(prefix: str, data: Mapping[str, Any], allowed: set[str]) -> None:
    for k in data:
        if k not in allowed:
            raise MissionError(f"{prefix}{k}", f"unknown key (allowed: {', '.join(sorted(allowed))})")


@dataclass(frozen=True)
class VehicleSettings:
    """Settings handed to the simulated vehicles (autopilot_sim VehicleConfig fields)."""

    flavour: str = "px4"
    """'px4' (the agent needs PX4 OFFBOARD; 'ardupilot' is not flown by this agent yet)."""
    vehicle_profile: str = "ideal"
    """How the simulated vehicles fly a setpoint (autopilot_sim.profiles): 'ideal', the first-order point
    mass with tau_v_s and accel_max_m_s2 below, or 'px4', PX4's offboard velocity loop with its default
    gains and an EKF2-like estimate (tau_v_s and accel_max_m_s2 then unused), or 'ardupilot',
    ArduCopter's jerk-limited shaper before its velocity PID, with the same estimate."""
    tau_v_s: float = 0.01
    """Velocity-tracking time constant. Short, so a velocity setpoint is reached within one
    control period, as the env's point mass does (closed-loop coverage tracks the env)."""
    accel_max_m_s2: float = 40.0
    """Acceleration limit: the env changes velocity by up to F_max*sqrt(2)/m*dt = 0.71 m/s per 0.1 s
    step; with tau_v_s = 0.01 s that needs ~70 m/s^2 peaks, 40 reaches it within ~2 physics ticks."""
    takeoff_speed_m_s: float = 3.0
    v_max_up_m_s: float = 3.0
    com_of_loss_t_s: float = 1.0
    home_lat_deg: float = 47.397742
    """Geodetic home = NED origin = centre of the area."""
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0


SETPOINT_RULES = ("auto", "rebase", "reference", "trajectory")


@dataclass(frozen=True)
class AgentSettings:
    """How the companion agents turn the policy's force into a setpoint (design.md#setpoint-rule)."""

    setpoint_rule: str = "auto"
    """'auto' (the default): 'rebase' on the ideal vehicle profile, 'reference' on px4 and ardupilot, the better
    of the two on each (``uavlink fidelity`` measures them). 'rebase': v_sp = clip_norm(v_measured + F/m dt, v_max), velocity only (the env's point mass,
    type_mask 0x9C7). 'reference': an integrated reference v_ref <- clip_norm(v_ref + F/m dt, v_max),
    re-based on the measured velocity only beyond WorldParams.reference_resync_m_s, sent with the
    feedforward F/m in afx/afy (type_mask 0x807): what a real autopilot's velocity loop tracks.
    'trajectory': 'reference' plus a position reference p_ref <- p_ref + v_ref dt (the env's point
    mass, walls included: uavlink.world.dynamics.reference_trajectory), re-based on the measured
    position beyond TRAJECTORY_RESYNC_M, sent with the velocity and the feedforward (type_mask
    0x800): the autopilot's position loop corrects the drift the velocity loop leaves."""


@dataclass(frozen=True)
class MeshSettings:
    extra_loss: float = 0.0
    """Probability of dropping a message that the channel allows (deterministic counter-based draw)."""
    latency_s: float = 0.0
    """Delivery latency (sim seconds). In lockstep a message later than the round budget is late."""
    round_budget_s: float = 0.02
    """Sim time a mesh round may take before its messages count as late (K rounds per 0.1 s step)."""
    round_guard_wall_s: float = 2.0
    """Lockstep: the radio closes a round after this much wall time even if a sender is missing."""
    drop_after_guards: int = 3
    """Lockstep: an agent whose messages missed this many guarded rounds in a row (it died) is no longer
    waited for, until its next message (the vehicles' barrier does the same). 0: wait for ever."""
    replay_window_steps: int = 20
    """Messages older than this many steps are rejected as too old (replay protection)."""


@dataclass(frozen=True)
class Event:
    t_s: float
    """Mission time (seconds after step 0) at which the event fires (at the first step >= t_s)."""
    action: str
    uav: int | None = None
    p: float | None = None
    nodes: tuple[int, ...] = ()
    to_xy_m: tuple[tuple[float, float], ...] = ()
    """move_nodes: new env-frame positions (x east, y north) of ``nodes``."""

    def step(self, dt_s: float) -> int:
        """The mission step at which the event fires."""
        return int(math.ceil(self.t_s / dt_s - 1e-9))


@dataclass(frozen=True)
class Mission:
    name: str
    num_uavs: int = 5
    num_nodes: int = 10
    comm: str = "rc"
    obs: str = "po"
    obs_profile: str = ""
    """'paper' or 'sensed' (``uavlink.world.OBS_PROFILES``); '' (the default): the actor file's. A mission
    is flown under its actor's profile (:func:`with_actor_profile`), which decides whether the world
    feeds each agent the UAVs within r_s."""
    seed: int = 0
    altitude_m: float = 20.0
    duration_s: float = 20.0
    checkpoint: str = ""
    """Path of the exported actor (``uavlink export``); relative paths are relative to the mission file."""
    description: str = ""
    channel: ChannelParams = field(default_factory=ChannelParams)
    world_overrides: Mapping[str, Any] = field(default_factory=dict)
    vehicle: VehicleSettings = field(default_factory=VehicleSettings)
    agent: AgentSettings = field(default_factory=AgentSettings)
    mesh: MeshSettings = field(default_factory=MeshSettings)
    link: LinkSettings = field(default_factory=LinkSettings)
    events: tuple[Event, ...] = ()
    stream_rates: Mapping[str, float] = field(default_factory=dict)
    """Telemetry rates the vehicles boot with [Hz] (MAVLink message name -> Hz, 0 = off); the others keep
    PX4's onboard-link defaults. The agents' SET_MESSAGE_INTERVAL requests at startup still win for the
    messages they ask about (PX4's precedence): see autopilot_sim.streams."""
    source: str = ""
    """The file it was loaded from (empty for an in-memory mission)."""

    @property
    def world(self) -> WorldParams:
        return WorldParams(
            num_uavs=self.num_uavs,
            num_nodes=self.num_nodes,
            comm=self.comm,
            obs=self.obs,
            **({"obs_profile": self.obs_profile} if self.obs_profile else {}),
            altitude_m=self.altitude_m,
            channel=self.channel,
            **dict(self.world_overrides),
        )

    @property
    def steps(self) -> int:
        return int(round(self.duration_s / self.world.dt_s))

    @property
    def setpoint_rule(self) -> str:
        """The agents' setpoint rule, 'auto' resolved by the vehicle profile."""
        rule = self.agent.setpoint_rule
        if rule != "auto":
            return rule
        return "rebase" if self.vehicle.vehicle_profile == "ideal" else "reference"

    def checkpoint_path(self) -> Path:
        p = Path(self.checkpoint)
        if not p.is_absolute() and self.source:
            p = (Path(self.source).resolve().parent / p).resolve()
        return p

    def replace(self, **kw: Any) -> Mission:
        return dataclasses.replace(self, **kw)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["world_overrides"] = dict(self.world_overrides)
        d["stream_rates"] = dict(self.stream_rates)
        return d


_TOP = {
    "name",
    "description",
    "num_uavs",
    "num_nodes",
    "comm",
    "obs",
    "obs_profile",
    "seed",
    "altitude_m",
    "duration_s",
    "checkpoint",
    "channel",
    "world",
    "vehicle",
    "agent",
    "mesh",
    "link",
    "events",
    "stream_rates",
}
_WORLD_ALLOWED = {
    "area_m",
    "coverage_radius_m",
    "sensing_radius_m",
    "node_speed_min_m_s",
    "node_speed_max_m_s",
    "max_speed_m_s",
    "max_force_n",
    "uav_mass_kg",
}


def _section(prefix: str, cls: type, data: Any) -> Any:
    if not isinstance(data, Mapping):
        raise MissionError(prefix.rstrip("."), f"must be a table, got {type(data).__name__}")
    flds = {f.name: f for f in dataclasses.fields(cls)}
    _check_keys(prefix, data, set(flds))
    kw = {}
    for k, v in data.items():
        default = getattr(cls(), k)
        key = prefix + k
        if isinstance(default, str):
            if not isinstance(v, str):
                raise MissionError(key, f"must be a string, got {v!r}")
        elif isinstance(default, int) and not isinstance(default, bool):
            _num(key, v, integer=True)
        else:
            _num(key, v)
        kw[k] = v
    try:
        return cls(**kw)
    except ValueError as exc:  # the dataclass' own validation names its field; translate to the key
        msg = str(exc)
        for k in kw:
            if k in msg:
                raise MissionError(prefix + k, msg) from exc
        raise MissionError(prefix.rstrip("."), msg) from exc


def _vehicle(data: Any) -> VehicleSettings:
    v = _section("vehicle.", VehicleSettings, data)
    if v.flavour != "px4":
        raise MissionError("vehicle.flavour", f"only 'px4' is flown by the agent, got {v.flavour!r}")
    if v.vehicle_profile not in VEHICLE_PROFILES:
        raise MissionError(
            "vehicle.vehicle_profile", f"must be one of {', '.join(VEHICLE_PROFILES)}, got {v.vehicle_profile!r}"
        )
    for k in ("tau_v_s", "accel_max_m_s2", "takeoff_speed_m_s", "v_max_up_m_s", "com_of_loss_t_s"):
        _num("vehicle." + k, getattr(v, k), lo=0.0, lo_open=True)
    _num("vehicle.home_lat_deg", v.home_lat_deg, lo=-90, hi=90)
    _num("vehicle.home_lon_deg", v.home_lon_deg, lo=-180, hi=180)
    return v


def _agent(data: Any) -> AgentSettings:
    a = _section("agent.", AgentSettings, data)
    if a.setpoint_rule not in SETPOINT_RULES:
        raise MissionError(
            "agent.setpoint_rule", f"must be one of {', '.join(SETPOINT_RULES)}, got {a.setpoint_rule!r}"
        )
    return a


def _mesh(data: Any) -> MeshSettings:
    m = _section("mesh.", MeshSettings, data)
    _num("mesh.extra_loss", m.extra_loss, lo=0.0, hi=1.0)
    _num("mesh.latency_s", m.latency_s, lo=0.0, hi=10.0)
    _num("mesh.round_budget_s", m.round_budget_s, lo=0.0, lo_open=True, hi=1.0)
    _num("mesh.round_guard_wall_s", m.round_guard_wall_s, lo=0.0, lo_open=True)
    _num("mesh.replay_window_steps", m.replay_window_steps, lo=1, integer=True)
    _num("mesh.drop_after_guards", m.drop_after_guards, lo=0, integer=True)
    return m


def _link(data: Any) -> LinkSettings:
    if not isinstance(data, Mapping):
        raise MissionError("link", f"must be a table, got {type(data).__name__}")
    _check_keys("link.", data, {f.name for f in dataclasses.fields(LinkSettings)})
    kw: dict[str, Any] = {}
    for k, v in data.items():
        key = "link." + k
        if k == "seed":
            kw[k] = _num(key, v, lo=0, integer=True)
        elif k in ("latency_ms", "jitter_ms", "reorder_ms"):
            kw[k] = float(_num(key, v, lo=0.0, hi=60_000.0))
        else:
            kw[k] = float(_num(key, v, lo=0.0, hi=1.0))
    return LinkSettings(**kw)


def _stream_rates(data: Any) -> dict[str, float]:
    if not isinstance(data, Mapping):
        raise MissionError(
            "stream_rates",
            "must be a table of MAVLink message name = Hz, "
            "e.g. stream_rates = { LOCAL_POSITION_NED = 10, ATTITUDE = 0 }",
        )
    out: dict[str, float] = {}
    for name, hz in data.items():
        key = f"stream_rates.{name}"
        if name == "HEARTBEAT":
            raise MissionError(key, "HEARTBEAT is fixed at 1 Hz (a client drops the link after 3 s without it)")
        if name not in PX4_STREAM_RATES_HZ:
            raise MissionError(key, f"unknown stream (known: {', '.join(STREAM_NAMES)})")
        v = float(_num(key, hz))
        if not 0.0 <= v <= MAX_STREAM_RATE_HZ:
            raise MissionError(
                key, f"must be a rate 0 < hz <= {MAX_STREAM_RATE_HZ:g}, or 0 to turn the stream off; got {hz!r}"
            )
        out[name] = v
    return out


def _event(i: int, data: Any, num_uavs: int, num_nodes: int, area_m: float) -> Event:
    pre = f"events[{i}]."
    if not isinstance(data, Mapping):
        raise MissionError(f"events[{i}]", "must be a table")
    if "action" not in data:
        raise MissionError(pre + "action", f"missing (one of {', '.join(EVENT_ACTIONS)})")
    action = data["action"]
    if action not in EVENT_ACTIONS:
        raise MissionError(pre + "action", f"must be one of {EVENT_ACTIONS}, got {action!r}")
    need = {
        "kill_agent": {"uav"},
        "kill_vehicle": {"uav"},
        "set_extra_loss": {"p"},
        "set_link_loss": {"uav", "p"},
        "move_nodes": {"nodes", "to_xy_m"},
    }[action]
    _check_keys(pre, data, {"t_s", "action"} | need)
    for k in sorted(need | {"t_s"}):
        if k not in data:
            raise MissionError(pre + k, f"missing (required by action {action!r})")
    t = float(_num(pre + "t_s", data["t_s"], lo=0.0))
    kw: dict[str, Any] = {}
    if "uav" in need:
        kw["uav"] = _num(pre + "uav", data["uav"], lo=0, hi=num_uavs - 1, integer=True)
    if "p" in need:
        kw["p"] = float(_num(pre + "p", data["p"], lo=0.0, hi=1.0))
    if action == "move_nodes":
        nodes, to = data["nodes"], data["to_xy_m"]
        if not isinstance(nodes, list) or not nodes:
            raise MissionError(pre + "nodes", "must be a non-empty list of node indices")
        for j, n in enumerate(nodes):
            _num(f"{pre}nodes[{j}]", n, lo=0, hi=num_nodes - 1, integer=True)
        if not isinstance(to, list) or len(to) != len(nodes):
            raise MissionError(pre + "to_xy_m", f"must be a list of {len(nodes)} [x, y] pairs")
        pts = []
        for j, xy in enumerate(to):
            if not isinstance(xy, list) or len(xy) != 2:
                raise MissionError(f"{pre}to_xy_m[{j}]", f"must be an [x, y] pair, got {xy!r}")
            pts.append(tuple(float(_num(f"{pre}to_xy_m[{j}]", c, lo=0.0, hi=area_m)) for c in xy))
        kw["nodes"] = tuple(int(n) for n in nodes)
        kw["to_xy_m"] = tuple(pts)
    return Event(t_s=t, action=action, **kw)


def mission_from_dict(data: Mapping[str, Any], source: str = "") -> Mission:
    """Validate a parsed TOML mapping into a :class:`Mission`."""
    _check_keys("", data, _TOP)
    if "name" not in data or not isinstance(data["name"], str) or not data["name"]:
        raise MissionError("name", "required, a non-empty string")
    kw: dict[str, Any] = {"name": data["name"], "source": source}
    if "description" in data:
        if not isinstance(data["description"], str):
            raise MissionError("description", "must be a string")
        kw["description"] = data["description"]
    if "num_uavs" in data:  # system ids 1..M: MAVLink's 255 is the ground station's
        kw["num_uavs"] = _num("num_uavs", data["num_uavs"], lo=1, hi=MAX_UAVS, integer=True)
    if "num_nodes" in data:
        kw["num_nodes"] = _num("num_nodes", data["num_nodes"], lo=1, hi=4 * MAX_UAVS, integer=True)
    if "comm" in data:
        if data["comm"] not in COMM_MODES:
            raise MissionError("comm", f"must be one of {COMM_MODES}, got {data['comm']!r}")
        kw["comm"] = data["comm"]
    if "obs" in data:
        if data["obs"] not in OBS_MODES:
            raise MissionError("obs", f"must be one of {OBS_MODES}, got {data['obs']!r}")
        kw["obs"] = data["obs"]
    if "obs_profile" in data:
        if data["obs_profile"] not in OBS_PROFILES:
            raise MissionError(
                "obs_profile", f"must be one of {OBS_PROFILES} (or left out: the actor's), got {data['obs_profile']!r}"
            )
        kw["obs_profile"] = data["obs_profile"]
    if "seed" in data:
        kw["seed"] = _num("seed", data["seed"], lo=0, integer=True)
    if "altitude_m" in data:
        kw["altitude_m"] = float(_num("altitude_m", data["altitude_m"], lo=2.0, hi=100.0))
    if "duration_s" in data:
        kw["duration_s"] = float(_num("duration_s", data["duration_s"], lo=0.1, lo_open=False, hi=3600.0))
    if "checkpoint" in data:
        if not isinstance(data["checkpoint"], str) or not data["checkpoint"]:
            raise MissionError("checkpoint", "must be a non-empty path string")
        kw["checkpoint"] = data["checkpoint"]
    else:
        raise MissionError("checkpoint", "required: the exported actor (the .pt file `uavlink export` writes)")
    if "channel" in data:
        kw["channel"] = _section("channel.", ChannelParams, data["channel"])
    if "world" in data:
        w = data["world"]
        if not isinstance(w, Mapping):
            raise MissionError("world", "must be a table")
        _check_keys("world.", w, _WORLD_ALLOWED)
        for k, v in w.items():
            _num("world." + k, v)
        kw["world_overrides"] = dict(w)
    if "vehicle" in data:
        kw["vehicle"] = _vehicle(data["vehicle"])
    if "agent" in data:
        kw["agent"] = _agent(data["agent"])
    if "mesh" in data:
        kw["mesh"] = _mesh(data["mesh"])
    if "stream_rates" in data:
        kw["stream_rates"] = _stream_rates(data["stream_rates"])
    if "link" in data:
        kw["link"] = _link(data["link"])
    m = Mission(**kw)
    try:
        wp = m.world
    except ValueError as exc:
        msg = str(exc)
        for k in m.world_overrides:
            if k in msg:
                raise MissionError("world." + k, msg) from exc
        raise MissionError("world", msg) from exc
    events = data.get("events", [])
    if not isinstance(events, list):
        raise MissionError("events", "must be an array of tables ([[events]])")
    evs = tuple(_event(i, e, m.num_uavs, m.num_nodes, wp.area_m) for i, e in enumerate(events))
    for i, e in enumerate(evs):
        if e.t_s > m.duration_s:
            raise MissionError(f"events[{i}].t_s", f"{e.t_s} s is after the mission's end ({m.duration_s} s)")
    return m.replace(events=tuple(sorted(evs, key=lambda e: e.t_s)))


def with_actor_profile(mission: Mission, actor_profile: str, actor: str = "the actor") -> Mission:
    """``mission`` flown by an actor of observation profile ``actor_profile``: the mission's own
    ``obs_profile`` must be empty (then it becomes the actor's) or equal to it. ``actor`` names the actor
    in the error."""
    if mission.obs_profile and mission.obs_profile != actor_profile:
        raise MissionError(
            "obs_profile",
            f"the mission asks for {mission.obs_profile!r} but {actor} was trained under {actor_profile!r}; "
            f"remove the key (the actor's profile is used) or fly an actor trained under {mission.obs_profile!r}",
        )
    return mission.replace(obs_profile=actor_profile)


def load_mission(path: str | Path) -> Mission:
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise MissionError("<file>", f"{path}: TOML syntax error: {exc}") from exc
    return mission_from_dict(data, source=str(path))


def shipped_missions() -> list[Path]:
    return sorted(MISSIONS_DIR.glob("*.toml"))
