"""The host's vehicles as autopilot_sim configures them: per-vehicle limits from the mission, start
points below the env's start positions, and the sim configuration (ports, tlogs, run mode)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from uavlink.flight.host.world_feed import WorldCore
from uavlink.flight.mission.model import Mission
from uavlink.flight.protocol.ports import Ports
from uavlink.world.frames import env_to_ned


def vehicle_config(mission: Mission) -> Any:
    """The sim's per-vehicle configuration from the mission's vehicle and world settings."""
    from autopilot_sim.params import VehicleConfig

    vs, p = mission.vehicle, mission.world
    fence_m = p.area_m / 2.0 + 10.0
    return VehicleConfig(
        vehicle_profile=vs.vehicle_profile,
        estimate_seed=mission.seed,
        tau_v_s=vs.tau_v_s,
        accel_max_m_s2=vs.accel_max_m_s2,
        takeoff_speed_m_s=vs.takeoff_speed_m_s,
        v_max_up_m_s=vs.v_max_up_m_s,
        com_of_loss_t_s=vs.com_of_loss_t_s,
        v_max_m_s=p.max_speed_m_s,
        home_lat_deg=vs.home_lat_deg,
        home_lon_deg=vs.home_lon_deg,
        home_alt_m=vs.home_alt_m,
        mis_takeoff_alt_m=min(max(p.altitude_m, 0.5), 100.0),
        # the mission's area (NED origin at its centre) plus the default 10 m margin
        geofence_north_m=(-fence_m, fence_m),
        geofence_east_m=(-fence_m, fence_m),
        stream_rates_hz=tuple(sorted(mission.stream_rates.items())),
    )


def ground_start_ned(world: WorldCore, area_m: float) -> tuple[tuple[float, float], ...]:
    """North/east (m) of the ground points below the env's start positions (NED origin = area centre)."""
    ned = env_to_ned(world.start_xy.astype(np.float64), 0.0, area_m)
    return tuple((float(n), float(e)) for n, e, _d in ned)


def sim_config(
    mission: Mission,
    out: Path,
    lockstep: bool,
    speedup: float,
    ports: Ports,
    initial: tuple[tuple[float, float], ...] | None,
    bind_host: str,
    lockstep_startup_timeout_s: float | None,
) -> Any:
    """The autopilot_sim configuration of the host's vehicles (the sim's own default startup timeout if None)."""
    from autopilot_sim.params import SimConfig

    link = mission.link.faults(mission.seed)
    return SimConfig(
        count=mission.world.num_uavs,
        vehicle=vehicle_config(mission),
        speedup=speedup,
        lockstep=lockstep,
        listen_base_port=ports.mav_listen,
        remote_base_port=ports.mav_remote,
        tlog_dir=str(out),
        initial_ned_m=initial,
        bind_host=bind_host,
        link=link if link.active else None,
        **({} if lockstep_startup_timeout_s is None else {"lockstep_startup_timeout_s": lockstep_startup_timeout_s}),
    )
