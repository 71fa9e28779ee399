"""Trainer, checkpoints, export, eval and CLI, on one tiny training run (module fixture)."""

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch

from policy.checkpoint import CheckpointError, load_actor, load_checkpoint, save_checkpoint
from policy.config import ConfigError, TrainConfig
from policy.evaluate import EvalError, evaluate, rollout
from policy.export import ExportError, export_actor
from policy.ppo import train
from policy.presets import PRESET_VALUES, make_config
from uavlink.cli import main as uavlink_main

# Tiny-budget learning check (3x3 UC FO, fixed seed): 16 envs x 50-step rollouts,
# 80 updates = 64k env steps (about 20 s on one busy core). The trainer's defaults
# otherwise, but a wider initial std (exploration matters most at this budget).
TINY = dict(
    num_uavs=3,
    num_nodes=3,
    comm="uc",
    obs="fo",
    total_steps=64_000,
    num_envs=16,
    num_steps=50,
    num_minibatches=4,
    update_epochs=2,
    init_log_std=-0.5,
    torch_threads=1,
    progress=False,
    seed=0,
    checkpoint_every=10,
)
#: The trained mean policy must beat uniformly random forces by this much coverage (absolute).
MARGIN = 0.04


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    cfg = make_config("ours", out_dir=str(out), run_name="tiny", **TINY)
    return train(cfg), cfg


def test_tiny_training_beats_random_policy(trained):
    result, cfg = trained
    ev = evaluate(result.checkpoint, episodes=16, milp=False)
    p = cfg.world_params()
    g = torch.Generator().manual_seed(0)
    rnd = rollout(lambda o: (torch.rand(16, p.num_uavs, 2, generator=g) * 2 - 1) * p.max_force_n, p, 16)
    random_cov = float(rnd["coverage"].mean())
    assert ev["coverage_mean"] >= random_cov + MARGIN, (ev["coverage_mean"], random_cov)


def test_run_folder_has_logs_and_checkpoints(trained):
    result, cfg = trained
    rd = result.run_dir
    assert (rd / "config.json").is_file() and list((rd / "tb").iterdir())
    rows = (rd / "progress.csv").read_text().splitlines()
    assert rows[0].startswith("global_step,update") and "charts/coverage" in rows[0] and "losses/policy" in rows[0]
    assert len(rows) == 1 + cfg.num_updates
    assert (rd / "checkpoints" / "step_000016000.pt").is_file() and result.checkpoint.name == "latest.pt"


def test_checkpoint_round_trip(trained, tmp_path):
    result, cfg = trained
    data = load_checkpoint(result.checkpoint)
    assert TrainConfig.from_dict(data["config"]) == cfg
    assert data["global_step"] == cfg.num_updates * cfg.batch_size
    again = save_checkpoint(tmp_path / "copy.pt", {k: v for k, v in data.items() if k not in ("format", "version")})
    data2 = load_checkpoint(again)
    for k in ("actor", "critic", "value_norm"):
        assert data2[k].keys() == data[k].keys()
        assert all(torch.equal(data2[k][n], data[k][n]) for n in data[k])
    a1, _, _ = load_actor(result.checkpoint)
    a2, _, _ = load_actor(again)
    obs = rollout_obs(cfg)
    with torch.no_grad():
        assert torch.equal(a1(obs), a2(obs))


def rollout_obs(cfg, b=4):
    from uavlink.env.vector_env import DroneConnectVectorEnv

    env = DroneConnectVectorEnv(b, params=cfg.world_params())
    obs, _ = env.reset(seed=123)
    for _ in range(5):
        obs, *_ = env.step(torch.ones(b, cfg.num_uavs, 2))
    return obs


def test_malformed_checkpoints_raise_clear_errors(trained, tmp_path):
    result, _ = trained
    good = load_checkpoint(result.checkpoint)
    with pytest.raises(CheckpointError, match="no such file"):
        load_checkpoint(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a torch checkpoint"):
        load_checkpoint(tmp_path / "junk.pt")
    torch.save([1, 2, 3], tmp_path / "list.pt")
    with pytest.raises(CheckpointError, match="top level is a list"):
        load_checkpoint(tmp_path / "list.pt")
    torch.save({**good, "format": "other"}, tmp_path / "fmt.pt")
    with pytest.raises(CheckpointError, match="format"):
        load_checkpoint(tmp_path / "fmt.pt")
    torch.save({k: v for k, v in good.items() if k != "critic"}, tmp_path / "nocritic.pt")
    with pytest.raises(CheckpointError, match=r"missing key\(s\) \['critic'\]"):
        load_checkpoint(tmp_path / "nocritic.pt")
    torch.save({**good, "config": {**good["config"], "bogus": 1}}, tmp_path / "cfg.pt")
    with pytest.raises(CheckpointError, match="unknown field"):
        load_checkpoint(tmp_path / "cfg.pt")
    bad_actor = dict(good["actor"])
    bad_actor["pi.fc2.weight"] = torch.zeros(3, 3)
    torch.save({**good, "actor": bad_actor}, tmp_path / "shape.pt")
    with pytest.raises(CheckpointError, match="actor weights do not fit"):
        load_actor(tmp_path / "shape.pt")

    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    torch.save({**good, "extra": Evil()}, tmp_path / "evil.pt")
    with pytest.raises(CheckpointError, match="weights_only"):
        load_checkpoint(tmp_path / "evil.pt")


def test_resume_continues_the_run(trained, tmp_path, capsys):
    result, cfg = trained
    more = cfg.replace(total_steps=cfg.total_steps + cfg.batch_size, out_dir=str(tmp_path))
    r2 = train(more, resume=str(result.checkpoint))
    assert cfg.anneal_lr  # a longer budget re-stretches the lr schedule: said, not silent
    assert "the annealed lr goes on from" in capsys.readouterr().err
    assert r2.global_step == cfg.total_steps + cfg.batch_size
    rows = (r2.run_dir / "progress.csv").read_text().splitlines()
    assert rows[-1].split(",")[1] == str(cfg.num_updates + 1)


EXPORT_CHECK = textwrap.dedent("""
    import sys, json, torch
    d = torch.load(sys.argv[1], weights_only=True)          # plain data: read without the project's code
    assert "policy" not in sys.modules and "uavlink" not in sys.modules
    assert d["format"] == "uavlink-actor" and set(d) == {"format", "version", "config", "state_dict"}
    from policy.actor_file import load_actor_file
    ex = {"config.json": ""}
    m = load_actor_file(sys.argv[1], ex)
    cfg = json.loads(ex["config.json"])
    assert json.loads(m.config_json) == cfg == d["config"] and cfg["num_rounds"] == m.num_rounds
    o = torch.load(sys.argv[2])
    s, c, pos = o["self"], o["comm_mask"], o["pos"]
    B, M = s.shape[:2]
    out = torch.zeros(B, M, 2)
    row = lambda k, e, i: o[k][e, i:i+1]
    for e in range(B):
        h0 = [m.encode(row("self", e, i), row("nodes", e, i), row("node_mask", e, i), row("uavs", e, i),
                       row("uav_mask", e, i)) for i in range(M)]
        h = list(h0)
        for k in range(m.num_rounds):
            new = []
            for i in range(M):
                nb = [j for j in range(M) if bool(c[e, i, j])]
                neigh = torch.stack([h[j][0] for j in nb])[None] if nb else torch.zeros(1, 0, m.message_dim)
                npos = pos[e, nb][None] if nb else torch.zeros(1, 0, 2)
                ones = torch.ones(1, len(nb), dtype=torch.bool)
                new.append(m.aggregate(k, h[i], neigh, ones, row("pos", e, i), npos))
            h = new
        for i in range(M):
            f = m.head(h0[i], h[i])
            assert f.dtype == torch.float32 and f.shape == (1, 2)
            out[e, i] = f[0]
    torch.save(out, sys.argv[3])
""")


def test_exported_actor_is_plain_data_and_matches_checkpoint(trained, tmp_path):
    result, cfg = trained
    path = export_actor(result.checkpoint, tmp_path / "actor.pt")
    actor, _, _ = load_actor(result.checkpoint)
    obs = rollout_obs(cfg)
    half = torch.zeros_like(obs["comm_mask"]) | (torch.rand(obs["comm_mask"].shape) < 0.5) & obs["comm_mask"]
    obs = dict(obs, comm_mask=half)
    torch.save(obs, tmp_path / "obs.pt")
    script = tmp_path / "check.py"
    script.write_text(EXPORT_CHECK)
    proc = subprocess.run(
        [sys.executable, str(script), str(path), str(tmp_path / "obs.pt"), str(tmp_path / "out.pt")],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    with torch.no_grad():
        expected = actor(obs)
    torch.testing.assert_close(torch.load(tmp_path / "out.pt"), expected, rtol=1e-5, atol=1e-5)


def test_a_joint_actor_cannot_export(tmp_path):
    cfg = make_config(
        "central",
        actor="joint",
        num_uavs=2,
        num_nodes=2,
        total_steps=64,
        num_envs=2,
        num_steps=32,
        num_minibatches=1,
        update_epochs=1,
        progress=False,
        out_dir=str(tmp_path),
        torch_threads=1,
    )
    r = train(cfg)
    with pytest.raises(ExportError, match="joint"):
        export_actor(r.checkpoint, tmp_path / "a.pt")
    with pytest.raises(EvalError, match="fixed to M=2"):
        evaluate(r.checkpoint, episodes=1, num_uavs=3, milp=False)


@pytest.mark.parametrize("preset", ["nocomm", "meanpool", "mappo", "central"])
def test_every_preset_trains_one_update(preset, tmp_path):
    cfg = make_config(
        preset,
        num_uavs=2,
        num_nodes=3,
        total_steps=64,
        num_envs=2,
        num_steps=32,
        num_minibatches=1,
        update_epochs=1,
        progress=False,
        out_dir=str(tmp_path),
        torch_threads=1,
    )
    r = train(cfg)
    ev = evaluate(r.checkpoint, episodes=2, milp=False)
    if preset in ("nocomm", "mappo", "central"):
        assert ev["comm_bytes_per_step"] == 0.0
    else:
        # h and the position (design.md#observation-and-messages)
        assert ev["comm_bytes_per_step"] == pytest.approx((4 * 64 + 8) * ev["mean_degree"] * 2)
    assert 0.0 <= ev["coverage_mean"] <= 1.0


def test_difference_rewards_train_on_each_uavs_own_reward(tmp_path):
    """reward_mode='difference': per-UAV values and advantages, and the run resumes and evaluates."""
    cfg = make_config(
        "ours",
        num_uavs=3,
        num_nodes=4,
        total_steps=128,
        num_envs=2,
        num_steps=32,
        num_minibatches=2,
        update_epochs=1,
        progress=False,
        out_dir=str(tmp_path),
        torch_threads=1,
        reward_mode="difference",
        run_name="dr",
    )
    r = train(cfg)
    ck = load_checkpoint(r.checkpoint)
    assert ck["critic"]["out.fc1.weight"].shape[1] == 8 * cfg.critic_hidden  # the per-UAV head
    r2 = train(cfg.replace(total_steps=192), resume=str(r.checkpoint))
    assert r2.global_step == 192
    ev = evaluate(r2.checkpoint, episodes=2, milp=False)
    assert 0.0 <= ev["coverage_mean"] <= 1.0
    with pytest.raises(ConfigError, match="reward_mode"):
        make_config("central", reward_mode="difference")
    assert make_config("ours").reward_mode == "difference"  # the preset; 'team' is the paper's reward
    assert make_config("nocomm").reward_mode == "team"


def test_mappo_preset_uses_mappo_hyperparameters():
    cfg = make_config("mappo")
    # lr of train_mpe_spread.sh (simple_spread), ppo_epoch 5 (Suggestion 3, harder tasks)
    assert (cfg.lr, cfg.critic_lr, cfg.gamma, cfg.gae_lambda, cfg.clip_coef) == (7e-4, 7e-4, 0.99, 0.95, 0.2)
    assert (cfg.update_epochs, cfg.num_minibatches, cfg.ent_coef, cfg.max_grad_norm) == (5, 1, 0.01, 10.0)
    assert (cfg.value_loss, cfg.vf_coef, cfg.feature_norm, cfg.anneal_lr) == ("huber", 1.0, True, False)
    assert cfg.actor == "mlp" and cfg.num_rounds == 0
    assert set(PRESET_VALUES) == {"ours", "nocomm", "meanpool", "mappo", "central"}


def test_config_validation_and_round_trip():
    cfg = make_config("ours", num_uavs=3)
    assert TrainConfig.from_dict(json.loads(cfg.to_json())) == cfg
    assert cfg.batch_size == cfg.num_envs * cfg.num_steps and cfg.minibatch_size * cfg.num_minibatches == cfg.batch_size
    assert cfg.run_name.startswith("ours_M3_N10_rc_po_s1_")
    with pytest.raises(ConfigError, match="num_minibatches"):
        make_config("ours", num_envs=3, num_steps=5, num_minibatches=2)
    with pytest.raises(ConfigError, match="unknown field"):
        TrainConfig.from_dict({**cfg.to_dict(), "lr_typo": 1})
    with pytest.raises(ConfigError, match="preset"):
        make_config("bogus")
    with pytest.raises(ConfigError, match="entity_layers needs actor = 'attention'"):
        make_config("mappo", entity_layers=1)
    assert make_config("central", entity_layers=1).entity_layers == 1  # central's network is the attention actor


def test_eval_transfer_and_json_cli(trained, capsys, tmp_path):
    result, _ = trained
    rc = uavlink_main(
        [
            "eval",
            str(result.checkpoint),
            "--episodes",
            "2",
            "--num-uavs",
            "5",
            "--num-nodes",
            "7",
            "--comm",
            "rc",
            "--obs",
            "po",
            "--json",
            "--cache-dir",
            str(tmp_path / "cache"),
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0
    data = json.loads(out)  # exactly one JSON object and nothing else
    assert out.count("\n") == 1
    assert (data["num_uavs"], data["num_nodes"], data["comm"], data["obs"]) == (5, 7, "rc", "po")
    # the training side of the record, which `uavlink table` groups seeds by
    assert data["trained"]["seed"] == result_cfg_seed(result)
    assert data["trained"]["global_step"] == load_checkpoint(result.checkpoint)["global_step"]
    assert (data["trained"]["num_uavs"], data["trained"]["num_nodes"]) != (5, 7)
    assert data["trained"]["config"]["seed"] == data["trained"]["seed"]  # the whole TrainConfig rides along
    assert 0 < data["milp_bound"] <= 1
    assert data["milp_ratio"] == pytest.approx(data["coverage_mean"] / data["milp_bound"])
    assert data["comm_bytes_per_step"] == pytest.approx((4 * 64 + 8) * data["mean_degree"] * 5)
    assert list((tmp_path / "cache").glob("milp_*.json"))


def result_cfg_seed(result) -> int:
    return json.loads((result.run_dir / "config.json").read_text())["seed"]


def test_cli_errors_and_milp_json(capsys, tmp_path):
    assert uavlink_main(["eval", str(tmp_path / "nope.pt")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert uavlink_main(["export", str(tmp_path / "nope.pt"), "--out", str(tmp_path / "a.pt")]) == 2
    capsys.readouterr()
    rc = uavlink_main(
        ["milp", "--num-uavs", "2", "--num-nodes", "3", "--episodes", "1", "--json", "--cache-dir", str(tmp_path / "c")]
    )
    data = json.loads(capsys.readouterr().out)
    assert rc == 0 and data["greedy_le_milp"]
    assert data["greedy"]["mean_coverage"] <= data["alpha0"]["mean_coverage"] + 1e-9
    assert data["alpha_pos"]["mean_coverage"] <= data["alpha0"]["mean_coverage"] + 1e-9
    with pytest.raises(SystemExit):
        uavlink_main(["train", "--preset", "nope"])


def test_eval_with_links_down_sends_nothing_and_matches_an_empty_graph(trained):
    """--no-messages: the actor attends to itself only, exactly as under an RC graph with no edges."""
    result, _ = trained
    ev = evaluate(result.checkpoint, episodes=3, milp=False, comm="uc", no_messages=True)
    assert ev["no_messages"] is True and ev["comm_bytes_per_step"] == 0.0
    actor, _, world = load_actor(str(result.checkpoint))
    p = world.replace(comm="uc")
    ref = rollout(lambda o: actor(dict(o, comm_mask=torch.zeros_like(o["comm_mask"]))), p, 3)
    assert ev["coverage_mean"] == pytest.approx(float(ref["coverage"].mean(1).mean()))
    full = evaluate(result.checkpoint, episodes=3, milp=False, comm="uc")
    assert full["comm_bytes_per_step"] > 0 and full["no_messages"] is False


def test_eval_link_length_is_the_mean_distance_of_the_linked_pairs():
    """Under UC every pair is linked, so the mean link length is the mean UAV-UAV distance of the
    positions each step's observation was made at (the start, then the state after each step)."""
    from uavlink.world import WorldParams

    p = WorldParams(num_uavs=3, num_nodes=4, comm="uc", obs="fo")
    g = torch.Generator().manual_seed(0)
    r = rollout(lambda o: (torch.rand(2, 3, 2, generator=g) * 2 - 1) * p.max_force_n, p, 2, snapshot_every=1)
    pos = np.concatenate([r["uav0"][:, None], r["snapshot_uav"][:, :-1]], axis=1)  # [E, T, M, 2]
    d = np.linalg.norm(pos[:, :, :, None] - pos[:, :, None, :], axis=-1)
    want = d.sum() / (d.shape[0] * d.shape[1] * 3 * 2)  # 6 directed pairs
    assert r["edges"].mean() == pytest.approx(6.0)
    assert r["link_m"].sum() / r["edges"].sum() == pytest.approx(want, rel=1e-5)


def test_a_moved_run_folder_resumes_in_its_new_place(tmp_path):
    """A run folder copied elsewhere (a sweep's run moved into another sweep's folder) continues there:
    its checkpoints and progress CSV grow in the copy, and the original folder is left as it was."""
    import shutil
    from pathlib import Path

    small = dict(TINY, total_steps=64, num_envs=2, num_steps=32, num_minibatches=2, update_epochs=1)
    cfg = make_config("ours", out_dir=str(tmp_path / "first"), run_name="r", **small)
    r = train(cfg)
    moved = tmp_path / "second" / "copied"
    shutil.copytree(r.run_dir, moved)
    before = sorted(p.name for p in (r.run_dir / "checkpoints").iterdir())
    r2 = train(cfg.replace(total_steps=128), resume=str(moved / "checkpoints" / "latest.pt"))
    assert Path(r2.run_dir) == moved and Path(r2.checkpoint) == moved / "checkpoints" / "latest.pt"
    assert r2.global_step == 128 and load_checkpoint(r2.checkpoint)["global_step"] == 128
    assert sorted(p.name for p in (r.run_dir / "checkpoints").iterdir()) == before
    assert load_checkpoint(r.checkpoint)["global_step"] == 64
