"""Ours (the committed checkpoint) against the greedy heuristic on the 50 evaluation episodes, by phase of
the episode: coverage, overlap, and how close the UAVs fly to each other. Run from the repository root:
    python experiments/ours_vs_greedy.py [CHECKPOINT]
"""

import sys
import numpy as np, torch

torch.set_num_threads(1)
from policy.evaluate import checkpoint_policy, rollout
from uavlink.env.heuristics import greedy_forces

pol, p = checkpoint_policy(sys.argv[1] if len(sys.argv) > 1 else "results/ours_team_5x10_rc_po.pt")
ro = rollout(pol, p, 50)
rg = rollout(None, p, 50, state_policy=lambda st: greedy_forces(st, p))
co, cg = ro["coverage"], rg["coverage"]
eo, eg = co.mean(1), cg.mean(1)
print("mean", eo.mean().round(3), eg.mean().round(3), "corr", np.corrcoef(eo, eg)[0, 1].round(2))
print("ours better in", int((eo > eg + 0.01).sum()), "worse in", int((eo < eg - 0.01).sum()), "of 50")
for a, b in ((0, 20), (20, 50), (50, 100), (100, 150), (150, 200)):
    print(
        f"steps {a:3d}-{b:3d}: ours {co[:, a:b].mean():.3f} greedy {cg[:, a:b].mean():.3f}  overlap ours {ro['overlap'][:, a:b].mean():.3f} greedy {rg['overlap'][:, a:b].mean():.3f}"
    )


# spread: mean pairwise UAV distance at snapshots
def spread(u):
    d = np.linalg.norm(u[:, :, :, None] - u[:, :, None, :], axis=-1)
    m = u.shape[2]
    return d.sum((-1, -2)) / (m * (m - 1))


so, sg = spread(ro["snapshot_uav"]), spread(rg["snapshot_uav"])
print(
    "mean pairwise UAV distance at snapshots (m): ours",
    so.mean(0).round(1)[[0, 4, 9, 14, 19]],
    "greedy",
    sg.mean(0).round(1)[[0, 4, 9, 14, 19]],
)


def mind(u):
    d = np.linalg.norm(u[:, :, :, None] - u[:, :, None, :], axis=-1)
    m = u.shape[2]
    d[:, :, range(m), range(m)] = 1e9
    return d.min(-1)


print(
    "fraction of UAVs with a neighbour closer than 12 m (end): ours",
    (mind(ro["snapshot_uav"])[:, -5:] < 12).mean().round(3),
    "greedy",
    (mind(rg["snapshot_uav"])[:, -5:] < 12).mean().round(3),
)
