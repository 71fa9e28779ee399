"""How much of the greedy heuristic's score comes from knowing where every UAV is, and how far a
controller with only the learned actor's information (sensed nodes, sensed UAVs) can go. Run from the
repository root:
    python experiments/greedy_information.py

`greedy_forces` calls a sensed node "mine" when no UAV at all is nearer to it: it reads the true
positions of the whole team, which no UAV of the 5x10 RC+PO task can sense. This variant keeps
everything else and compares only against the UAVs within r_s (the UAV entities that the learned
actor gets under PO). `disk_sensed_only` keeps that information but picks, instead of the centroid,
the point (a sensed node or the midpoint of two) that puts the most of its nodes within 0.9 r_cov,
optionally leading the nodes by their velocity. All are scored on the 50 evaluation episodes of `uavlink eval`, with the
per-phase coverage and the fraction of sensed nodes (nodes within r_s of some UAV).
"""

import numpy as np
import torch

from policy.evaluate import rollout
from uavlink.env.heuristics import greedy_forces, steer
from uavlink.world import WorldParams, uav_node_distance_m
from uavlink.world.observation import sensing_mask

torch.set_num_threads(1)


def mine_sensed_only(uav: np.ndarray, dist: np.ndarray, p: WorldParams) -> np.ndarray:
    """[B, M, N] bool: node l is mine if I sense it and no UAV that I sense is strictly nearer to it."""
    sensed = sensing_mask(dist, p)
    pair = np.linalg.norm(uav[:, :, None, :] - uav[:, None, :, :], axis=-1)  # [B, M, M]
    known = (pair <= p.sensing_radius_m) if p.obs == "po" else np.ones_like(pair, dtype=bool)
    nearer = dist[:, None, :, :] < dist[:, :, None, :]  # [B, i, k, N]; k = i never is
    return sensed & ~(nearer & known[..., None]).any(axis=2)


def greedy_sensed_only(state, p: WorldParams) -> np.ndarray:
    uav = np.asarray(state.uav_pos_m, dtype=np.float64)
    vel = np.asarray(state.uav_vel_m_s, dtype=np.float64)
    node = np.asarray(state.node_pos_m, dtype=np.float64)
    mine = mine_sensed_only(uav, uav_node_distance_m(uav, node), p).astype(np.float64)
    count = mine.sum(-1, keepdims=True)
    return steer((mine @ node) / np.maximum(count, 1.0), count, uav, vel, p)


def disk_sensed_only(state, p: WorldParams, lead_s: float = 0.0) -> np.ndarray:
    uav = np.asarray(state.uav_pos_m, dtype=np.float64)
    vel = np.asarray(state.uav_vel_m_s, dtype=np.float64)
    node = np.asarray(state.node_pos_m, dtype=np.float64) + lead_s * np.asarray(state.node_vel_m_s, np.float64)
    mine = mine_sensed_only(uav, uav_node_distance_m(uav, node), p).astype(np.float64)
    b, m, n = mine.shape
    cand = np.concatenate([node, (0.5 * (node[:, :, None] + node[:, None, :])).reshape(b, n * n, 2)], 1)
    inside = np.linalg.norm(cand[:, :, None] - node[:, None], axis=-1) <= 0.9 * p.coverage_radius_m  # [B, C, N]
    score = np.einsum("bcn,bmn->bmc", inside.astype(np.float64), mine)
    score -= 1e-3 * np.linalg.norm(cand[:, None] - uav[:, :, None], axis=-1)  # ties: the nearer point
    best = score.argmax(-1)  # [B, M]
    target = np.take_along_axis(cand, best[..., None].repeat(2, -1), 1)
    return steer(target, mine.sum(-1, keepdims=True), uav, vel, p)


def main() -> None:
    p = WorldParams(num_uavs=5, num_nodes=10, comm="rc", obs="po")
    for name, fn in (
        ("greedy (whole team known)", greedy_forces),
        ("greedy, sensed UAVs only", greedy_sensed_only),
        ("disk, sensed UAVs only", disk_sensed_only),
        ("disk, sensed only, lead 1 s", lambda st, p: disk_sensed_only(st, p, lead_s=1.0)),
    ):
        r = rollout(None, p, 50, state_policy=lambda st, fn=fn: fn(st, p))
        c = r["coverage"]
        phases = " ".join(f"{a}-{b}: {c[:, a:b].mean():.3f}" for a, b in ((0, 50), (50, 100), (100, 150), (150, 200)))
        print(
            f"{name:30s} coverage {c.mean():.3f} (episodes' std {c.mean(1).std():.3f}) overlap "
            f"{r['overlap'].mean():.3f} | by steps {phases}"
        )


if __name__ == "__main__":
    main()
