"""The batched training path equals the per-UAV path that the flight stack runs.

The same exported actor is run two ways on the same env states: the trainer's batched
``actor(obs)`` over the env's observation dict, and the flight stack's own decision code
(``uavlink.flight.agent.decision.decide_all`` on the inputs a live agent gets: its telemetry, the sensed
nodes and UAVs, the messages with h and position along the comm graph). The forces must agree.
"""

import numpy as np
import pytest
import torch

from policy.checkpoint import load_actor
from policy.export import export_actor
from policy.ppo import build_run
from policy.presets import make_config
from uavlink.env.vector_env import DroneConnectVectorEnv
from uavlink.flight.agent.decision import Actor, decide_all
from uavlink.flight.runs.reference import sensed_inputs


@pytest.mark.parametrize(
    "preset,overrides",
    [
        ("ours", {}),  # the paper's observation profile: the other UAVs only through messages
        ("ours", {"obs_profile": "sensed"}),
        ("ours", {"num_rounds": 2, "update_fn": "mlp", "obs_profile": "sensed"}),
        ("ours", {"message_pos": False}),  # the first version's encoding
        ("ours", {"entity_layers": 1, "obs_profile": "sensed"}),
        # zero output layer at init: redrawn below, so messages count
        ("ours", {"update_fn": "residual", "obs_profile": "sensed"}),
        ("ours", {"update_fn": "residual_ln", "obs_profile": "sensed"}),
        ("mappo", {"obs_profile": "sensed"}),
        ("mappo", {}),
    ],
)
@pytest.mark.parametrize("obs", ["po", "fo"])
def test_batched_path_equals_the_flight_stack_path(tmp_path, preset, overrides, obs):
    cfg = make_config(preset, num_uavs=4, num_nodes=6, obs=obs, head_gain=1.0, **overrides)
    _, actor, critic, vn, oa, oc = build_run(cfg, torch.Generator().manual_seed(3))
    for rnd in getattr(actor, "rounds", []):
        if cfg.update_fn.startswith("residual"):
            fc2 = rnd.upd.mlp.fc2 if cfg.update_fn == "residual" else rnd.upd.fc2
            torch.nn.init.orthogonal_(fc2.weight, gain=1.0, generator=torch.Generator().manual_seed(4))
    data = {
        "config": cfg.to_dict(),
        "world": cfg.world_params().to_dict(),
        "actor": actor.state_dict(),
        "critic": critic.state_dict(),
        "value_norm": vn.state_dict(),
        "global_step": 0,
        "update": 0,
    }
    path = export_actor(data, tmp_path / "actor.pt")
    batched, _, p = load_actor(data)
    flight = Actor(path)
    env = DroneConnectVectorEnv(3, params=p)
    obs_d, _ = env.reset(seed=5)
    g = torch.Generator().manual_seed(0)
    checked = 0
    for step in range(25):
        with torch.no_grad():
            want = batched(obs_d).numpy()
        st = env.state
        node_vel = st.node_vel_m_s
        for b in range(3):
            inputs = sensed_inputs(
                step,
                st.uav_pos_m[b].numpy(),
                st.uav_vel_m_s[b].numpy(),
                p.altitude_m,
                st.node_pos_m[b].numpy(),
                node_vel[b].numpy(),
                p,
            )
            adj = obs_d["comm_mask"][b].numpy()
            decisions, _ = decide_all(flight, p, inputs, adj)
            got = np.stack([d.force_n for d in decisions])
            np.testing.assert_allclose(got, want[b], rtol=1e-4, atol=1e-4)
            checked += 1
        force = (torch.rand(3, p.num_uavs, 2, generator=g) * 2 - 1) * p.max_force_n
        obs_d, *_ = env.step(force)
    assert checked == 75
    # the two paths really read the same inputs: a force far from zero somewhere
    assert np.abs(want).max() > 0.5
