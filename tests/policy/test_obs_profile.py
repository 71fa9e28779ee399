"""The two observation profiles (design.md#observation-and-messages), one field read by the world, the
actor and the stored configs: under 'paper' the other UAVs reach a UAV only through messages, under
'sensed' the UAVs within r_s are entities too. Stored configs with the older boolean uav_entities load
as the profile they ran under."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from policy.actor import build_actor
from policy.actor_file import load_actor_file
from policy.checkpoint import load_actor
from policy.cli_args import parse_sets
from policy.config import ConfigError, TrainConfig
from policy.export import export_actor
from policy.presets import make_config
from uavlink.cli import main as uavlink_main
from uavlink.world import WorldParams, initial_state, observe

REPO = Path(__file__).resolve().parents[2]
CKPT = REPO / "results" / "ours_5x10_rc_po.pt"

# UAVs 0 and 1 are 10 m apart; UAV 2 is 42 m from UAV 0, within r_s = 45 m but beyond the radio's
# reach (about 28 m unshadowed), before and after it moves.
UAVS = [[30.0, 30.0], [20.0, 30.0], [72.0, 30.0]]
MOVED = [[30.0, 30.0], [20.0, 30.0], [30.0, 72.0]]
NODES = [[25.0, 35.0], [60.0, 60.0], [80.0, 20.0]]


def _world(profile: str) -> WorldParams:
    return WorldParams(num_uavs=3, num_nodes=3, comm="rc", obs="po", sensing_radius_m=45.0, obs_profile=profile)


def _obs(p: WorldParams, uav_xy) -> dict[str, torch.Tensor]:
    """The world's own observation (core.observe) of a state with the UAVs at ``uav_xy``, at rest."""
    st = initial_state(np.asarray([7], np.int64), p, np.float32)
    st = st.replace(
        uav_pos_m=np.asarray([uav_xy], np.float32),
        uav_vel_m_s=np.zeros((1, 3, 2), np.float32),
        node_pos_m=np.asarray([NODES], np.float32),
    )
    return {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in observe(st, p).as_dict().items()}


def _actor(profile: str):
    cfg = make_config("ours", num_uavs=3, num_nodes=3, obs_profile=profile, head_gain=1.0)
    return build_actor(cfg, 5.0, torch.Generator().manual_seed(0), sensing_radius_m=45.0).eval()


@pytest.mark.parametrize("profile", ["paper", "sensed"])
def test_a_sensed_uav_that_is_no_neighbour_moves_the_others_only_under_sensed(profile):
    p = _world(profile)
    before, after = _obs(p, UAVS), _obs(p, MOVED)
    for o in (before, after):  # the stimulus: UAV 2 has no link, by the world's own comm mask
        assert not o["comm_mask"][0, 2].any() and not o["comm_mask"][0, :, 2].any()
        assert o["comm_mask"][0, 0, 1]  # and UAVs 0 and 1 do exchange messages
    actor = _actor(profile)
    with torch.no_grad():
        a, b = actor(before), actor(after)
    if profile == "paper":
        assert not before["uav_mask"].any() and not after["uav_mask"].any()
        torch.testing.assert_close(a[0, :2], b[0, :2], rtol=0, atol=0)
        assert not torch.equal(a[0, 2], b[0, 2])  # UAV 2 itself sees its new place
    else:
        assert before["uav_mask"][0, 0, 2] and after["uav_mask"][0, 0, 2]  # UAV 0 senses UAV 2 both times
        assert (a[0, 0] - b[0, 0]).abs().max() > 1e-3


def test_the_paper_observation_is_the_sensed_one_without_the_uavs():
    sensed, paper = _obs(_world("sensed"), UAVS), _obs(_world("paper"), UAVS)
    assert sensed["uav_mask"].any()
    for k in sensed:
        assert paper[k].shape == sensed[k].shape and paper[k].dtype == sensed[k].dtype, k
        if k in ("uavs", "uav_mask"):
            assert not paper[k].any(), k
        else:
            assert torch.equal(paper[k], sensed[k]), k


def test_the_world_validates_the_profile():
    with pytest.raises(ValueError, match="obs_profile"):
        WorldParams(obs_profile="full")
    with pytest.raises(ConfigError, match="obs_profile"):
        make_config("ours", obs_profile="full")
    assert WorldParams().obs_profile == "paper" and TrainConfig().obs_profile == "paper"


def test_presets_paper_by_default_and_central_sensed():
    ours = make_config("ours")
    assert ours.obs_profile == "paper" and ours.lr == 2e-3 and ours.world_params().obs_profile == "paper"
    central = make_config("central", comm="uc", obs="fo")
    assert central.obs_profile == "sensed" and central.world_params().obs_profile == "sensed"
    assert make_config("ours", obs_profile="sensed").world_params().obs_profile == "sensed"


@pytest.mark.parametrize("flag,profile", [(False, "paper"), (True, "sensed")])
def test_a_stored_uav_entities_flag_loads_as_its_profile_and_builds_the_same_actor(flag, profile):
    today = make_config("ours", obs_profile=profile, run_name="r").to_dict()
    stored = {k: v for k, v in today.items() if k != "obs_profile"}
    stored["uav_entities"] = flag
    cfg = TrainConfig.from_dict(stored)
    assert cfg.obs_profile == profile and cfg == TrainConfig.from_dict(today)
    old = build_actor(cfg, 5.0, torch.Generator().manual_seed(1)).state_dict()
    new = build_actor(TrainConfig.from_dict(today), 5.0, torch.Generator().manual_seed(1)).state_dict()
    assert {k: v.shape for k, v in old.items()} == {k: v.shape for k, v in new.items()}
    assert all(torch.equal(old[k], new[k]) for k in old)
    assert any(k.startswith("f_u.") for k in old) == (profile == "sensed")
    with pytest.raises(ConfigError, match="contradicts"):
        TrainConfig.from_dict({**stored, "obs_profile": "sensed" if profile == "paper" else "paper"})


def test_the_committed_checkpoint_and_actor_load_as_sensed():
    actor, cfg, world = load_actor(CKPT)
    assert cfg.obs_profile == "sensed" and world.obs_profile == "sensed" and actor.obs_profile == "sensed"
    assert "uav_entities" in torch.load(CKPT, map_location="cpu", weights_only=True)["config"]
    m = load_actor_file(REPO / "results" / "ours_5x10_rc_po_actor.pt")
    assert m.obs_profile == "sensed" and json.loads(m.config_json)["obs_profile"] == "sensed"


def test_an_actor_file_in_the_older_names_loads_under_its_profile(tmp_path):
    cfg = make_config("ours", num_uavs=3, num_nodes=4, obs_profile="paper", run_name="r")
    actor = build_actor(cfg, 5.0, torch.Generator().manual_seed(2))
    data = {"config": cfg.to_dict(), "world": cfg.world_params().to_dict(), "actor": actor.state_dict()}
    path = export_actor({**data, "critic": {}, "global_step": 0}, tmp_path / "a.pt")
    raw = torch.load(path, map_location="cpu", weights_only=True)
    assert raw["config"]["obs_profile"] == "paper" and raw["config"]["world"]["obs_profile"] == "paper"
    meta = raw["config"]  # rewrite it as an export written before obs_profile existed
    meta.pop("obs_profile")
    meta["uav_entities"] = False
    meta["world"].pop("obs_profile")
    meta["train_config"].pop("obs_profile")
    meta["train_config"]["uav_entities"] = False
    torch.save(raw, tmp_path / "old.pt")
    m = load_actor_file(tmp_path / "old.pt")
    assert m.obs_profile == "paper" and not m.senses_uavs
    assert json.loads(m.config_json)["obs_profile"] == "paper"


def test_the_removed_flag_is_a_clear_error(capsys):
    with pytest.raises(ConfigError, match="obs_profile=paper"):
        parse_sets(["uav_entities=false"])
    with pytest.raises(ConfigError, match="replaced by obs_profile"):
        make_config("ours", uav_entities=True)
    rc = uavlink_main(["train", "--steps", "1", "--set", "uav_entities=false", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "uav_entities is replaced by obs_profile" in err and len(err.strip().splitlines()) == 1


def test_train_takes_the_profile_flag(tmp_path):
    out = tmp_path / "runs"
    common = ["train", "--num-uavs", "2", "--num-nodes", "3", "--steps", "16", "--num-envs", "2"]
    common += ["--num-steps", "8", "--out", str(out), "--no-progress", "--set", "num_minibatches=2"]
    assert uavlink_main([*common, "--obs-profile", "sensed", "--run-name", "s"]) == 0
    assert uavlink_main([*common, "--run-name", "p"]) == 0
    for name, profile in (("s", "sensed"), ("p", "paper")):
        _, cfg, world = load_actor(out / name / "checkpoints" / "latest.pt")
        assert cfg.obs_profile == world.obs_profile == profile
