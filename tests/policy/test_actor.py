"""The dual-attention actor (paper section III): invariances, locality, the per-UAV path, any M, finite gradients."""

import pytest
import torch

from policy.actor import DualAttentionActor, JointActor, MLPActor
from policy.critic import SetCritic
from uavlink.world import WorldParams
from uavlink.world.observation import encode_nodes, encode_self, encode_uavs

VARIANTS = {
    "ours": dict(num_rounds=1, update_fn="gru", entity_agg="attention", obs_profile="sensed", message_pos=True),
    "k2_mlp": dict(num_rounds=2, update_fn="mlp", entity_agg="attention", obs_profile="sensed", message_pos=True),
    "nocomm": dict(num_rounds=0, entity_agg="attention", obs_profile="sensed"),
    "meanpool": dict(num_rounds=1, update_fn="gru", entity_agg="mean", obs_profile="sensed", message_pos=True),
    "nodeonly": dict(num_rounds=1, update_fn="gru", entity_agg="attention"),  # the paper's first version
    # self-attention among the sensed entities before the pooling (entity_layers, not in the paper)
    "entity_attn": dict(
        num_rounds=1, update_fn="gru", entity_agg="attention", obs_profile="sensed", message_pos=True, entity_layers=1
    ),
    # h_k = h_{k-1} + MLP([h; m]) (update_fn 'residual'); its zero output layer is redrawn in make_actor
    "residual": dict(
        num_rounds=2, update_fn="residual", entity_agg="attention", obs_profile="sensed", message_pos=True
    ),
    "residual_ln": dict(
        num_rounds=1, update_fn="residual_ln", entity_agg="attention", obs_profile="sensed", message_pos=True
    ),
}


def wake_residual_rounds(actor, seed=1):
    """A residual round starts as the identity (its output layer is zero), so messages could not show in
    an invariance test; give those layers random weights."""
    g = torch.Generator().manual_seed(seed)
    for rnd in actor.rounds:
        fc2 = rnd.upd.mlp.fc2 if hasattr(rnd.upd, "mlp") else getattr(rnd.upd, "fc2", None)
        if fc2 is not None and not fc2.weight.any():
            torch.nn.init.orthogonal_(fc2.weight, gain=1.0, generator=g)
    return actor


def make_actor(name, seed=0):
    g = torch.Generator().manual_seed(seed)
    # head_gain 1.0: a non-trivial head, so that a missed dependency shows in the actions
    return wake_residual_rounds(DualAttentionActor(64, generator=g, head_gain=1.0, **VARIANTS[name])).double().eval()


def world_obs(uav_xy, uav_vel, node_xy, node_vel, comm, p):
    """The env's observation dict ([B, ...]) through the world's own encoding, with a given comm mask."""
    s = encode_self(uav_xy, uav_vel, p)
    nf, nm = encode_nodes(uav_xy, node_xy, node_vel, p)
    uf, um = encode_uavs(uav_xy, uav_vel, p)
    return {"self": s, "nodes": nf, "node_mask": nm, "uavs": uf, "uav_mask": um, "comm_mask": comm, "pos": uav_xy}


def random_obs(b, m, n, seed=0, p_link=0.5, obs="po"):
    """Random positions in a 60 m square (so that some entities lie within r_s = 30 m and some do not)."""
    g = torch.Generator().manual_seed(seed)
    p = WorldParams(num_uavs=m, num_nodes=n, obs=obs, obs_profile="sensed")
    uav = torch.rand(b, m, 2, generator=g, dtype=torch.float64) * 60
    node = torch.rand(b, n, 2, generator=g, dtype=torch.float64) * 60
    uvel = torch.randn(b, m, 2, generator=g, dtype=torch.float64) * 3
    nvel = torch.randn(b, n, 2, generator=g, dtype=torch.float64)
    a = torch.rand(b, m, m, generator=g) < p_link
    comm = (a | a.transpose(1, 2)) & ~torch.eye(m, dtype=torch.bool)
    return world_obs(uav, uvel, node, nvel, comm, p)


def as_float(obs):
    return {k: v.float() if v.is_floating_point() else v for k, v in obs.items()}


def permute_uavs(obs, perm):
    out = {k: v[:, perm] for k, v in obs.items()}
    for k in ("uavs", "uav_mask", "comm_mask"):
        out[k] = out[k][:, :, perm]
    return out


def decentralized(actor, obs):
    """Each UAV runs encode / aggregate / head alone, on messages (h, position) from its neighbours only."""
    b, m = obs["self"].shape[:2]
    out = torch.zeros(b, m, 2, dtype=obs["self"].dtype)
    for e in range(b):

        def row(k: str, i: int, e: int = e) -> torch.Tensor:
            return obs[k][e, i : i + 1]

        h0 = [
            actor.encode(row("self", i), row("nodes", i), row("node_mask", i), row("uavs", i), row("uav_mask", i))
            for i in range(m)
        ]
        h = list(h0)
        for k in range(actor.num_rounds):
            new = []
            for i in range(m):
                nb = [j for j in range(m) if obs["comm_mask"][e, i, j]]
                d = h[i].shape[-1]
                neigh = torch.stack([h[j][0] for j in nb])[None] if nb else torch.zeros(1, 0, d, dtype=h[i].dtype)
                npos = obs["pos"][e, nb][None] if nb else torch.zeros(1, 0, 2, dtype=h[i].dtype)
                new.append(
                    actor.aggregate(k, h[i], neigh, torch.ones(1, len(nb), dtype=torch.bool), row("pos", i), npos)
                )
            h = new
        for i in range(m):
            out[e, i] = actor.head(h0[i], h[i])[0]
    return out


@pytest.mark.parametrize("name", list(VARIANTS))
def test_batched_equals_decentralized(name):
    actor = make_actor(name)
    obs = random_obs(3, 5, 7, seed=1)
    with torch.no_grad():
        batched = actor(obs)
        dec = decentralized(actor, obs)
    assert batched.shape == (3, 5, 2)
    torch.testing.assert_close(batched, dec, rtol=1e-9, atol=1e-9)


def test_batched_equals_decentralized_float32():
    actor = make_actor("ours").float()
    obs = as_float(random_obs(4, 6, 9, seed=2))
    with torch.no_grad():
        torch.testing.assert_close(actor(obs), decentralized(actor, obs), rtol=1e-5, atol=1e-5)


def test_padding_slots_in_aggregate_are_ignored():
    actor = make_actor("ours")
    h = torch.randn(1, 64, dtype=torch.float64)
    real = torch.randn(1, 2, 64, dtype=torch.float64)
    padded = torch.cat([real, torch.randn(1, 3, 64, dtype=torch.float64)], 1)
    mask = torch.tensor([[True, True, False, False, False]])
    pos = torch.tensor([[10.0, 20.0]], dtype=torch.float64)
    real_pos = torch.tensor([[[15.0, 22.0], [5.0, 30.0]]], dtype=torch.float64)
    padded_pos = torch.cat([real_pos, torch.rand(1, 3, 2, dtype=torch.float64) * 100], 1)
    a = actor.aggregate(0, h, real, torch.ones(1, 2, dtype=torch.bool), pos, real_pos)
    b = actor.aggregate(0, h, padded, mask, pos, padded_pos)
    torch.testing.assert_close(a, b)
    moved = actor.aggregate(0, h, real, torch.ones(1, 2, dtype=torch.bool), pos, real_pos + 3.0)
    assert not torch.allclose(a, moved)  # the senders' positions are read (message_pos)


@pytest.mark.parametrize("name", list(VARIANTS))
def test_permuting_uavs_permutes_actions(name):
    """With UAV entities and positions in the messages: relabelling the UAVs relabels the actions."""
    actor = make_actor(name)
    obs = random_obs(2, 6, 5, seed=3, p_link=0.7)
    perm = torch.tensor([3, 0, 5, 1, 4, 2])
    with torch.no_grad():
        base = actor(obs)
        moved = actor(permute_uavs(obs, perm))
    torch.testing.assert_close(moved, base[:, perm])
    assert not torch.allclose(base[:, 0], base[:, 1])  # the actions do differ per UAV


@pytest.mark.parametrize("name", list(VARIANTS))
def test_permuting_nodes_changes_nothing(name):
    actor = make_actor(name)
    obs = random_obs(2, 4, 8, seed=4)
    perm = torch.randperm(8, generator=torch.Generator().manual_seed(0))
    moved = dict(obs, nodes=obs["nodes"][:, :, perm], node_mask=obs["node_mask"][:, :, perm])
    with torch.no_grad():
        torch.testing.assert_close(actor(moved), actor(obs))


@pytest.mark.parametrize("name", ["ours", "meanpool", "k2_mlp", "entity_attn"])
def test_non_neighbour_has_no_effect(name):
    actor = make_actor(name)
    obs = random_obs(1, 4, 6, seed=5)
    # UAV 0 talks only with UAV 1; UAV 3 is not within K hops of 0 (1 is isolated from 2 and 3).
    # UAV 3 is also not sensed by 0 or 1, so that only a message could carry its change.
    c = torch.zeros_like(obs["comm_mask"])
    c[0, 0, 1] = c[0, 1, 0] = True
    c[0, 2, 3] = c[0, 3, 2] = True
    um = obs["uav_mask"].clone()
    um[0, :2, 3] = False
    base_obs = dict(obs, comm_mask=c, uav_mask=um, uavs=obs["uavs"] * um[..., None])
    far_obs = {k: v.clone() for k, v in base_obs.items()}
    far_obs["self"][0, 3] = -far_obs["self"][0, 3]
    far_obs["nodes"][0, 3] = torch.randn_like(far_obs["nodes"][0, 3])
    far_obs["node_mask"][0, 3] = True
    far_obs["pos"][0, 3] += 7.0
    near_obs = {k: v.clone() for k, v in base_obs.items()}
    near_obs["self"][0, 1] = -near_obs["self"][0, 1]  # a neighbour's change must reach UAV 0 (so this test can fail)
    with torch.no_grad():
        base, far, near = actor(base_obs), actor(far_obs), actor(near_obs)
    torch.testing.assert_close(far[0, :2], base[0, :2])
    assert not torch.allclose(far[0, 3], base[0, 3])
    assert not torch.allclose(near[0, 0], base[0, 0])


def _obs_from_world(uav_xy, node_xy, p, comm, uav_vel=None):
    uav = torch.tensor(uav_xy, dtype=torch.float32)[None]
    node = torch.tensor(node_xy, dtype=torch.float32)[None]
    vel = torch.zeros_like(node) + 0.5
    uvel = torch.zeros_like(uav) if uav_vel is None else torch.tensor(uav_vel, dtype=torch.float32)[None]
    return world_obs(uav, uvel, node, vel, comm, p)


@pytest.mark.parametrize("name", ["ours", "entity_attn"])
def test_node_outside_sensing_radius_has_no_effect(name):
    """Through the world's own PO encoding: moving a node that UAV 0 and its neighbour do not sense
    leaves UAV 0's action unchanged; the far UAV 2 that senses it reacts."""
    p = WorldParams(num_uavs=3, num_nodes=3, obs="po", obs_profile="sensed")
    actor = make_actor(name).float()
    uav = [[10.0, 10.0], [30.0, 10.0], [90.0, 80.0]]
    comm = torch.tensor([[[False, True, False], [True, False, False], [False, False, False]]])
    a = _obs_from_world(uav, [[15.0, 12.0], [35.0, 20.0], [90.0, 90.0]], p, comm)
    b = _obs_from_world(uav, [[15.0, 12.0], [35.0, 20.0], [80.0, 70.0]], p, comm)
    assert not a["node_mask"][0, 0, 2] and not a["node_mask"][0, 1, 2] and a["node_mask"][0, 2, 2]
    with torch.no_grad():
        fa, fb = actor(a), actor(b)
    torch.testing.assert_close(fa[0, :2], fb[0, :2])
    assert not torch.allclose(fa[0, 2], fb[0, 2])


@pytest.mark.parametrize("name", ["ours", "entity_attn"])
def test_uav_outside_sensing_radius_has_no_effect(name):
    """Through the world's own PO encoding, with no links: moving and turning UAV 2 outside r_s of UAV 0
    leaves UAV 0's action unchanged; moving it inside r_s changes it (so the test can fail)."""
    p = WorldParams(num_uavs=3, num_nodes=2, obs="po", obs_profile="sensed")
    actor = make_actor(name).float()
    nodes = [[12.0, 14.0], [70.0, 70.0]]
    comm = torch.zeros(1, 3, 3, dtype=torch.bool)
    base = _obs_from_world([[10.0, 10.0], [25.0, 10.0], [80.0, 80.0]], nodes, p, comm)
    far = _obs_from_world(
        [[10.0, 10.0], [25.0, 10.0], [60.0, 75.0]], nodes, p, comm, uav_vel=[[0.0, 0.0], [0.0, 0.0], [-4.0, 3.0]]
    )
    near = _obs_from_world([[10.0, 10.0], [25.0, 10.0], [30.0, 25.0]], nodes, p, comm)
    assert base["uav_mask"][0, 0].tolist() == [False, True, False] and not far["uav_mask"][0, 0, 2]
    assert near["uav_mask"][0, 0, 2]
    with torch.no_grad():
        a0, af, an = actor(base), actor(far), actor(near)
    torch.testing.assert_close(af[0, 0], a0[0, 0])
    assert not torch.allclose(an[0, 0], a0[0, 0])
    # the node-only encoding ignores even a sensed UAV
    nodeonly = make_actor("nodeonly").float()
    with torch.no_grad():
        torch.testing.assert_close(nodeonly(near)[0, 0], nodeonly(base)[0, 0])


@pytest.mark.parametrize("m", [1, 2, 7])
def test_any_number_of_uavs(m):
    actor = make_actor("ours")
    critic = SetCritic(32).double()
    obs = random_obs(3, m, 4, seed=6)
    with torch.no_grad():
        out = actor(obs)
        torch.testing.assert_close(out, decentralized(actor, obs))
        v = critic(torch.rand(3, m, 4, dtype=torch.float64), torch.rand(3, 4, 4, dtype=torch.float64))
    assert out.shape == (3, m, 2) and v.shape == (3,)
    assert torch.isfinite(out).all() and (out.abs() <= actor.max_force_n).all()


@pytest.mark.parametrize("name", ["ours", "meanpool", "entity_attn"])
def test_empty_sensed_set_gives_zero_summary_and_finite_gradients(name):
    actor = make_actor(name)
    obs = random_obs(2, 3, 5, seed=7)
    nm, um = obs["node_mask"].clone(), obs["uav_mask"].clone()
    nm[0], um[0] = False, False  # env 0: no UAV senses anything
    nm[1, 1], um[1, 1] = False, False  # env 1: UAV 1 senses nothing
    obs = dict(obs, node_mask=nm, uav_mask=um, nodes=obs["nodes"] * nm[..., None], uavs=obs["uavs"] * um[..., None])
    h0 = actor.encode(obs["self"], obs["nodes"], nm, obs["uavs"], um)
    assert torch.equal(h0[0, :, 32:], torch.zeros(3, 32, dtype=h0.dtype))
    assert torch.equal(h0[1, 1, 32:], torch.zeros(32, dtype=h0.dtype))
    out = actor(obs)
    assert torch.isfinite(out).all()
    out.sum().backward()
    grads = [p.grad for p in actor.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    assert actor.f_e.fc1.weight.grad.abs().sum() > 0  # env 1's sensed nodes still train f_e


def test_entity_layers_zero_is_the_paper_actor_and_one_relates_the_entities():
    """entity_layers = 0 draws exactly the paper actor's weights. With one layer, a node's contribution
    depends on where the other sensed nodes are: moving node 1 changes node 0's embedding after the layer,
    which the paper's pooling (each entity scored on its own) never does."""
    g0, g1 = torch.Generator().manual_seed(0), torch.Generator().manual_seed(0)
    paper = DualAttentionActor(64, generator=g0, **VARIANTS["ours"])
    zero = DualAttentionActor(64, generator=g1, entity_layers=0, **VARIANTS["ours"])
    assert paper.state_dict().keys() == zero.state_dict().keys()
    assert all(torch.equal(paper.state_dict()[k], zero.state_dict()[k]) for k in paper.state_dict())
    layer = make_actor("entity_attn").entity_attn[0]
    e = torch.randn(3, 32, dtype=torch.float64)
    owner, slot = torch.zeros(3, dtype=torch.long), torch.arange(3)
    mask = torch.ones(1, 4, dtype=torch.bool)
    mask[0, 3] = False  # one padded slot
    out = layer(e, owner, slot, mask)
    moved = layer(torch.cat([e[:1], e[1:2] + 1.0, e[2:]]), owner, slot, mask)
    assert not torch.allclose(out[0], moved[0])


def test_actions_are_newtons_within_fmax():
    g = torch.Generator().manual_seed(0)
    actor = DualAttentionActor(64, max_force_n=5.0, generator=g, head_gain=100.0).eval()
    obs = as_float(random_obs(4, 3, 4, seed=8))
    with torch.no_grad():
        out = actor(obs)
    assert (out.abs() <= 5.0).all() and out.abs().max() > 4.0


def test_mlp_and_joint_actor_shapes_and_uav_permutation():
    g = torch.Generator().manual_seed(0)
    mlp = MLPActor(5, generator=g, head_gain=1.0, num_uavs=4, obs_profile="sensed").double()
    obs = random_obs(2, 4, 5, seed=9)
    perm = torch.tensor([2, 0, 3, 1])
    with torch.no_grad():
        base = mlp(obs)
        torch.testing.assert_close(
            mlp(
                dict(
                    obs,
                    self=obs["self"][:, perm],
                    nodes=obs["nodes"][:, perm],
                    node_mask=obs["node_mask"][:, perm],
                    uavs=obs["uavs"][:, perm],
                    uav_mask=obs["uav_mask"][:, perm],
                )
            ),
            base[:, perm],
        )
        # the padded observation holds the other UAVs: moving one changes the others' actions
        moved = random_obs(2, 4, 5, seed=9)
        moved["uavs"] = moved["uavs"] * 0.5
        assert not torch.allclose(mlp(moved), base)
    joint = JointActor(4, 5, hidden=32, generator=g, obs_profile="sensed").double()
    assert joint(obs).shape == (2, 4, 2)
    with pytest.raises(ValueError, match="M=4"):
        joint(random_obs(2, 3, 5))


def test_bounded_log_std_stays_inside_its_bounds():
    g = torch.Generator().manual_seed(0)
    actor = DualAttentionActor(
        64, generator=g, bounded_std=True, log_std_min=-3.0, log_std_max=-0.25, init_log_std=-0.5
    )
    torch.testing.assert_close(actor.action_log_std(), torch.full((2,), -0.5))
    with torch.no_grad():
        actor.log_std.fill_(1e6)
    assert (actor.action_log_std() <= -0.25).all()
    with torch.no_grad():
        actor.log_std.fill_(-1e6)
    assert (actor.action_log_std() >= -3.0).all()
    free = DualAttentionActor(64, generator=g, init_log_std=-0.5)
    with torch.no_grad():
        free.log_std.fill_(2.0)
    assert (free.action_log_std() == 2.0).all()  # the first version: unbounded


def test_critic_is_permutation_invariant():
    critic = SetCritic(32, generator=torch.Generator().manual_seed(0)).double()
    g = torch.Generator().manual_seed(1)
    uav = torch.rand(3, 5, 4, generator=g, dtype=torch.float64) * 2 - 1
    nodes = torch.rand(3, 10, 4, generator=g, dtype=torch.float64) * 2 - 1
    with torch.no_grad():
        v = critic(uav, nodes)
        v_perm = critic(uav[:, torch.randperm(5, generator=g)], nodes[:, torch.randperm(10, generator=g)])
        v_other = critic(uav.flip(0), nodes)
    torch.testing.assert_close(v, v_perm)
    assert not torch.allclose(v, v_other.flip(0))  # it does read the UAV-node geometry
    assert critic(uav[:, :1], nodes[:, :1]).shape == (3,)


@pytest.mark.parametrize("name", ["residual", "residual_ln"])
def test_a_residual_round_starts_as_no_messages_and_can_learn_them(name):
    """update_fn 'residual' / 'residual_ln': at initialisation h_K = h0, so the actor is the nocomm
    function of its own weights (cutting every link changes nothing), yet the round's output layer gets
    a gradient."""
    g = torch.Generator().manual_seed(0)
    actor = DualAttentionActor(64, generator=g, head_gain=1.0, **VARIANTS[name]).double()
    obs = random_obs(3, 4, 5, seed=11, p_link=1.0)
    cut = dict(obs, comm_mask=torch.zeros_like(obs["comm_mask"]))
    out = actor.forward_pre(obs)
    h0 = actor.encode(obs["self"], obs["nodes"], obs["node_mask"], obs["uavs"], obs["uav_mask"])
    torch.testing.assert_close(out, actor.head_pre(h0, h0), rtol=0, atol=1e-12)
    torch.testing.assert_close(out, actor.forward_pre(cut), rtol=0, atol=1e-12)
    out.pow(2).sum().backward()
    upd = actor.rounds[-1].upd
    assert (upd.mlp.fc2 if name == "residual" else upd.fc2).weight.grad.abs().sum() > 0
    # once it has learnt something, the messages count
    wake_residual_rounds(actor)
    with torch.no_grad():
        assert not torch.allclose(actor.forward_pre(obs), actor.forward_pre(cut))
