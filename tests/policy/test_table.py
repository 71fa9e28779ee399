"""`uavlink table`: seeds of one setting are pooled into mean +- std; anything else stays apart."""

import json

import pytest

from policy.presets import make_config
from policy.table import TableError, aggregate, load_evals, markdown
from uavlink.cli import main as uavlink_main


def _eval(
    tmp_path,
    name,
    *,
    preset="ours",
    seed=1,
    cov=0.5,
    ratio=0.6,
    m=5,
    n=10,
    comm="rc",
    obs="po",
    trained=None,
    steps=2_000_000,
    overrides=None,
):
    tr = dict(num_uavs=m, num_nodes=n, comm=comm, obs=obs) if trained is None else dict(trained)
    cfg = make_config(
        preset,
        num_uavs=tr["num_uavs"],
        num_nodes=tr["num_nodes"],
        comm=tr["comm"],
        obs=tr["obs"],
        seed=seed,
        run_name=name,
        **(overrides or {}),
    )
    tr.update(seed=seed, global_step=steps, config=cfg.to_dict())
    data = dict(
        preset=preset,
        trained=tr,
        num_uavs=m,
        num_nodes=n,
        comm=comm,
        obs=obs,
        episodes=50,
        seeds=[10000, 10049],
        coverage_mean=cov,
        overlap_rate=0.2,
        milp_ratio=ratio,
        comm_bytes_per_step=100.0,
    )
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(data))
    return path


def test_seeds_pool_and_settings_stay_apart(tmp_path):
    paths = [
        _eval(tmp_path, "a1", seed=1, cov=0.4, ratio=0.5),
        _eval(tmp_path, "a2", seed=2, cov=0.6, ratio=0.7),
        _eval(tmp_path, "m1", preset="mappo", cov=0.3),
        _eval(tmp_path, "fo", obs="fo", cov=0.55),
        _eval(tmp_path, "short", seed=1, steps=1_024_000, cov=0.45),
        _eval(tmp_path, "xfer", m=3, n=6, trained=dict(num_uavs=5, num_nodes=10, comm="rc", obs="po")),
        _eval(tmp_path, "tuned", seed=1, overrides=dict(ent_coef=0.5, lr=1e-4), cov=0.1),
    ]
    rows = aggregate(load_evals(paths))
    assert len(rows) == 6
    assert rows[-1].preset == "ours (ent_coef=0.5, lr=0.0001)" and rows[-1].seeds == (1,)
    ours = rows[0]
    assert ours.seeds == (1, 2)
    assert ours.coverage == pytest.approx((0.5, 0.1))  # population std over the two seeds
    assert ours.ratio == pytest.approx((0.6, 0.1))
    assert rows[-2].trained == "5x10 RC+PO" and rows[0].trained == ""
    text = markdown(rows)
    assert "0.500 ± 0.100" in text and "| 1,2 |" in text
    assert text.count("\n") == len(rows) + 1


def test_bad_inputs_are_named(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(TableError, match="bad.json"):
        load_evals([bad])
    old = tmp_path / "old.json"
    old.write_text(
        json.dumps(
            dict(
                preset="ours",
                trained={"num_uavs": 5},
                num_uavs=5,
                num_nodes=10,
                comm="rc",
                obs="po",
                episodes=50,
                coverage_mean=0.5,
            )
        )
    )
    with pytest.raises(TableError, match="re-run"):
        load_evals([old])
    dup = [_eval(tmp_path, "d1", seed=3), _eval(tmp_path, "d2", seed=3)]
    with pytest.raises(TableError, match="same training seed"):
        aggregate(load_evals(dup))
    assert uavlink_main(["table", str(bad)]) == 2
    assert "bad.json" in capsys.readouterr().err


def test_a_links_down_eval_is_its_own_row(tmp_path):
    a = _eval(tmp_path, "a", seed=1)
    b = _eval(tmp_path, "b", seed=1, cov=0.3)
    data = json.loads(b.read_text())
    data["no_messages"] = True
    b.write_text(json.dumps(data))
    rows = aggregate(load_evals([a, b]))
    assert [r.preset for r in rows] == ["ours", "ours, links down at eval"]


def test_first_version_configs_and_reference_rows_are_labelled(tmp_path):
    """A config stored before the UAV entities existed is not pooled with today's `ours`; the greedy and
    re-planner rows of `uavlink eval --reference` (real evaluations, 2 episodes) get their own labels."""
    from policy.evaluate import evaluate_reference
    from uavlink.world import WorldParams

    new = _eval(tmp_path, "new", seed=1, cov=0.6)
    old = _eval(tmp_path, "old", seed=1, cov=0.5)
    data = json.loads(old.read_text())
    for k in ("obs_profile", "message_pos", "bounded_std"):
        del data["trained"]["config"][k]
    old.write_text(json.dumps(data))
    world = WorldParams(num_uavs=2, num_nodes=3, episode_steps=20)
    refs = []
    for name in ("greedy", "replanner"):
        ev = evaluate_reference(name, world, episodes=2, cache_dir=None)
        assert ev["episodes"] == 2 and 0.0 <= ev["coverage_mean"] <= 1.0 and "milp_ratio" in ev
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps(ev))
        refs.append(path)
    rows = aggregate(load_evals([new, old, *refs]))
    assert [r.preset for r in rows] == [
        "ours",
        "ours (bounded_std=False, message_pos=False)",  # its profile, 'paper', is today's default
        "greedy heuristic (reference)",
        "full-information MILP re-planner (reference)",
    ]
    assert rows[2].reference and not rows[0].reference
    assert "| - | - |" in markdown(rows)


def test_eval_reference_cli(capsys):
    assert uavlink_main(["eval"]) == 2
    assert "--reference" in capsys.readouterr().err
    rc = uavlink_main(
        [
            "eval",
            "--reference",
            "greedy",
            "--num-uavs",
            "2",
            "--num-nodes",
            "3",
            "--episodes",
            "1",
            "--no-milp",
            "--json",
            "--no-progress",
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0 and out.count("\n") == 1
    data = json.loads(out)
    assert data["preset"] == "greedy" and data["trained"]["reference"] and data["num_uavs"] == 2


def test_a_run_stored_before_a_field_existed_keeps_its_legacy_value(tmp_path):
    """A config written before ``reward_mode`` existed trained on the team reward: it gets its own row,
    labelled so, and does not pool with today's ours (difference rewards) of the same seed."""
    now = _eval(tmp_path, "now", seed=1, cov=0.65)
    old = _eval(tmp_path, "old", seed=1, cov=0.62)
    data = json.loads(old.read_text())
    del data["trained"]["config"]["reward_mode"]
    old.write_text(json.dumps(data))
    rows = aggregate(load_evals([now, old]))
    assert [r.preset for r in rows] == ["ours", "ours (reward_mode=team)"]
