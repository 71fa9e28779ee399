"""The env reference: the same exported actor flown in the world core (no MAVLink), on the
flight's scenario (key = scenario_key(seed, 0)), for the summary's comparison.

Scripted events are not applied here: the reference is the undisturbed policy.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from uavlink.flight.agent.decision import Actor, StepInputs, decide_all
from uavlink.world import core
from uavlink.world.metrics import uav_node_distance_m
from uavlink.world.observation import sensing_mask, uav_sensing_mask
from uavlink.world.params import WorldParams
from uavlink.world.rng import scenario_key


def sensed_inputs(
    step: int,
    uav_xy: np.ndarray,
    uav_vel: np.ndarray,
    alt_m: float,
    node_xy: np.ndarray,
    node_vel: np.ndarray,
    p: WorldParams,
) -> list[StepInputs]:
    """Per-UAV inputs from [M,2] UAV and [N,2] node arrays (the sensing rules of the shared observation)."""
    dist = uav_node_distance_m(uav_xy[None], node_xy[None])[0]  # [M, N]
    mask = sensing_mask(dist, p)
    umask = uav_sensing_mask(uav_node_distance_m(uav_xy, uav_xy), p)  # [M, M]
    out = []
    for i in range(uav_xy.shape[0]):
        idx = np.nonzero(mask[i])[0].astype(np.int64)
        uidx = np.nonzero(umask[i])[0].astype(np.int64)
        out.append(
            StepInputs(
                step,
                uav_xy[i].astype(np.float32),
                uav_vel[i].astype(np.float32),
                float(alt_m),
                idx,
                node_xy[idx].astype(np.float32),
                node_vel[idx].astype(np.float32),
                uidx,
                uav_xy[uidx].astype(np.float32),
                uav_vel[uidx].astype(np.float32),
            )
        )
    return out


def reference_rollout(actor: Actor, p: WorldParams, seed: int, steps: int) -> dict[str, Any]:
    key = np.asarray([scenario_key(seed, 0)], np.int64)
    st = core.initial_state(key, p)
    cov, overlap, traj = [], [], [st.uav_pos_m[0].copy()]
    for k in range(steps):
        inputs = sensed_inputs(
            k, st.uav_pos_m[0], st.uav_vel_m_s[0], p.altitude_m, st.node_pos_m[0], st.node_vel_m_s[0], p
        )
        _, adj = core.comm_graph(st, p)
        decisions, _ = decide_all(actor, p, inputs, adj[0], batched=True)  # bit-equal to one by one, faster
        force = np.stack([d.force_n for d in decisions])[None].astype(np.float32)
        st, stats, _ = core.step(st, force, p)
        cov.append(float(stats.coverage[0]))
        overlap.append(float(stats.overlap_rate[0]))
        traj.append(st.uav_pos_m[0].copy())
    return {
        "coverage_per_step": cov,
        "coverage_mean": float(np.mean(cov)) if cov else 0.0,
        "overlap_rate": float(np.mean(overlap)) if overlap else 0.0,
        "uav_xy": np.stack(traj).tolist(),
    }
