"""Typed, validated parameters of the DroneConnect world.

Every number of the world, channel and observation sections of docs/explanation/design.md is a field
here with its design default, so the env, the trainer and the flight stack read one object and cannot
drift.
A bad value raises ``ValueError`` naming the field, at construction time.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

COMM_MODES = ("uc", "rc")
_RESPONSE_FIELDS = ("response_tau_s", "response_tau_max_s", "response_accel_max_m_s2", "reference_resync_m_s")
OBS_MODES = ("fo", "po")
OBS_PROFILES = ("paper", "sensed")
"""What a UAV's observation holds besides itself (design.md#observation-and-messages): 'paper', the
sensed nodes only (the other UAVs reach it through messages); 'sensed', the nodes and the other UAVs
within r_s (all under FO)."""


def _positive(obj: Any, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
            raise ValueError(f"{type(obj).__name__}.{name} must be a finite number > 0, got {value!r}")


def _finite(obj: Any, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{type(obj).__name__}.{name} must be a finite number, got {value!r}")


@dataclass(frozen=True)
class ChannelParams:
    """The 60 GHz UAV-to-UAV channel of the paper (Polese et al.), design.md#channel."""

    carrier_hz: float = 60.48e9
    """f_c, carrier frequency."""
    n_ci: float = 2.25
    """Close-in path-loss exponent."""
    shadow_sigma_db: float = 3.56
    """Standard deviation of the log-normal shadowing X_ij."""
    tau_db: float = 10.0
    """Connectivity threshold: an edge exists iff SNR >= tau."""
    tx_power_dbm: float = 20.0
    tx_gain_dbi: float = 10.0
    rx_gain_dbi: float = 10.0
    ref_distance_m: float = 1.0
    """d_0 of the close-in model; distances below it are clamped to it."""
    bandwidth_hz: float = 2.16e9
    """IEEE 802.11ad channel width; sets the thermal noise (the paper gives no P_n)."""
    noise_figure_db: float = 10.0
    speed_of_light_m_s: float = 299_792_458.0
    shadow_correlation: float = 0.0
    """Reserved for a temporally correlated shadowing option; only 0 (i.i.d. per step) is implemented."""

    def __post_init__(self) -> None:
        _positive(self, "carrier_hz", "n_ci", "ref_distance_m", "bandwidth_hz", "speed_of_light_m_s")
        _finite(self, "tau_db", "tx_power_dbm", "tx_gain_dbi", "rx_gain_dbi", "noise_figure_db")
        _finite(self, "shadow_sigma_db")
        if self.shadow_sigma_db < 0:
            raise ValueError(f"ChannelParams.shadow_sigma_db must be >= 0, got {self.shadow_sigma_db!r}")
        if self.shadow_correlation != 0.0:
            raise ValueError("ChannelParams.shadow_correlation: only 0.0 (i.i.d. shadowing) is implemented")

    @property
    def noise_dbm(self) -> float:
        """P_n = -174 dBm/Hz + 10 log10(B) + NF (design.md: -70.66 dBm)."""
        return -174.0 + 10.0 * math.log10(self.bandwidth_hz) + self.noise_figure_db

    @property
    def fspl_ref_db(self) -> float:
        """PL_FS,d0(f_c) = 20 log10(4 pi f_c d0 / c) (design.md: 68.08 dB)."""
        return 20.0 * math.log10(4.0 * math.pi * self.carrier_hz * self.ref_distance_m / self.speed_of_light_m_s)

    @property
    def link_budget_db(self) -> float:
        """SNR at d0 with no shadowing: P_t + G_t + G_r - PL_FS,d0 - P_n."""
        return self.tx_power_dbm + self.tx_gain_dbi + self.rx_gain_dbi - self.fspl_ref_db - self.noise_dbm

    @property
    def nominal_range_m(self) -> float:
        """Distance at which the unshadowed SNR equals tau (about 28 m by default)."""
        return self.ref_distance_m * 10.0 ** ((self.link_budget_db - self.tau_db) / (10.0 * self.n_ci))


@dataclass(frozen=True)
class WorldParams:
    """DroneConnect world, design.md#world and #observation-and-messages. Units are in the names."""

    num_uavs: int = 5
    num_nodes: int = 10
    comm: str = "rc"
    """'uc' (complete graph) or 'rc' (SNR-threshold graph)."""
    obs: str = "po"
    """'fo' (every node sensed) or 'po' (nodes within sensing_radius_m)."""
    obs_profile: str = "paper"
    """'paper' (the entities are the sensed nodes; the other UAVs are known only from their messages)
    or 'sensed' (the other UAVs within sensing_radius_m, all under 'fo', are entities too). 'paper' is
    the paper's implementation and the default; see ``OBS_PROFILES``."""
    area_m: float = 100.0
    dt_s: float = 0.1
    episode_steps: int = 200
    altitude_m: float = 20.0
    uav_mass_kg: float = 1.0
    max_force_n: float = 5.0
    max_speed_m_s: float = 10.0
    node_speed_min_m_s: float = 0.5
    node_speed_max_m_s: float = 2.0
    coverage_radius_m: float = 12.0
    sensing_radius_m: float = 30.0
    lambda_cov: float = 1.0
    lambda_dist: float = 0.1
    message_dim: int = 64
    """d of the message embedding; sets the reported bytes per step."""
    response_tau_s: float = 0.0
    """Vehicle response (design.md#vehicle-response): 0, the paper's point mass, whose velocity is its
    setpoint at once. Above 0 the velocity follows an integrated reference v_ref <- clip_norm(v_ref +
    F/m dt, v_max) with this first-order time constant plus the feedforward F/m
    (``dynamics.velocity_response``, the function the ``px4`` vehicle profile of autopilot_sim steps)."""
    response_tau_max_s: float = 0.0
    """Above ``response_tau_s``: each episode draws its time constant uniformly in
    [response_tau_s, response_tau_max_s] from its scenario key (a randomised response to train on)."""
    response_accel_max_m_s2: float = 9.81
    """Acceleration-norm limit of the vehicle response (PX4: g tan(MPC_TILTMAX_AIR = 45 deg))."""
    reference_resync_m_s: float = 2.0
    """The reference is re-based on the measured velocity where the two differ by more than this (the
    vehicle could not follow it); also the agent's ``reference`` setpoint rule's bound."""
    channel: ChannelParams = field(default_factory=ChannelParams)

    def __post_init__(self) -> None:
        for name in ("num_uavs", "num_nodes", "episode_steps", "message_dim"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"WorldParams.{name} must be an integer >= 1, got {value!r}")
        if self.comm not in COMM_MODES:
            raise ValueError(f"WorldParams.comm must be one of {COMM_MODES}, got {self.comm!r}")
        if self.obs not in OBS_MODES:
            raise ValueError(f"WorldParams.obs must be one of {OBS_MODES}, got {self.obs!r}")
        if self.obs_profile not in OBS_PROFILES:
            raise ValueError(f"WorldParams.obs_profile must be one of {OBS_PROFILES}, got {self.obs_profile!r}")
        _positive(
            self,
            "area_m",
            "dt_s",
            "uav_mass_kg",
            "max_force_n",
            "max_speed_m_s",
            "node_speed_max_m_s",
            "coverage_radius_m",
            "sensing_radius_m",
        )
        _finite(self, "altitude_m", "lambda_cov", "lambda_dist", "node_speed_min_m_s")
        _finite(self, "response_tau_s", "response_tau_max_s")
        _positive(self, "response_accel_max_m_s2", "reference_resync_m_s")
        if self.response_tau_s < 0 or (self.response_tau_max_s and self.response_tau_max_s < self.response_tau_s):
            raise ValueError(
                "WorldParams.response_tau_s must be >= 0 and response_tau_max_s 0 or >= it, "
                f"got {self.response_tau_s!r} and {self.response_tau_max_s!r}"
            )
        if self.response_tau_max_s and self.response_tau_s <= 0:
            raise ValueError("WorldParams.response_tau_max_s needs response_tau_s > 0 (the range's lower end)")
        if self.altitude_m < 0:
            raise ValueError(f"WorldParams.altitude_m must be >= 0, got {self.altitude_m!r}")
        if not 0 < self.node_speed_min_m_s <= self.node_speed_max_m_s:
            raise ValueError(
                "WorldParams.node_speed_min_m_s must be > 0 and <= node_speed_max_m_s, "
                f"got {self.node_speed_min_m_s!r} and {self.node_speed_max_m_s!r}"
            )
        if not isinstance(self.channel, ChannelParams):
            raise ValueError(f"WorldParams.channel must be a ChannelParams, got {type(self.channel).__name__}")

    # Derived quantities live here, in one place.
    @property
    def senses_uavs(self) -> bool:
        """Whether the other UAVs are entities of a UAV's observation (``obs_profile`` 'sensed')."""
        return self.obs_profile == "sensed"

    @property
    def has_response(self) -> bool:
        """True when the UAVs follow a first-order response instead of the point mass."""
        return self.response_tau_s > 0

    @property
    def bytes_per_message(self) -> int:
        """A float32 embedding of message_dim values (design.md: 64 * 4 bytes)."""
        return 4 * self.message_dim

    def replace(self, **changes: Any) -> WorldParams:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """All fields; the vehicle-response ones only when they differ from the point mass's defaults, so a
        stored world of a point-mass run is what it was before they existed (``from_dict`` fills them in)."""
        d = dataclasses.asdict(self)
        for f in dataclasses.fields(self):
            if f.name in _RESPONSE_FIELDS and d[f.name] == f.default:
                del d[f.name]
        return d

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> WorldParams:
        """Build from a plain mapping (a checkpoint, a mission file); unknown keys are an error."""
        data = dict(data)
        channel = data.pop("channel", {}) or {}
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"WorldParams: unknown field(s) {unknown}")
        if isinstance(channel, ChannelParams):
            ch = channel
        else:
            ch_known = {f.name for f in dataclasses.fields(ChannelParams)}
            ch_unknown = sorted(set(channel) - ch_known)
            if ch_unknown:
                raise ValueError(f"ChannelParams: unknown field(s) {ch_unknown}")
            ch = ChannelParams(**channel)
        return cls(channel=ch, **data)
