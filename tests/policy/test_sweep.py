"""`uavlink sweep`: a grid of train + eval trials, in-process without Ray and on a local Ray when installed."""

import json
import textwrap

import pytest

from policy import sweep as sweep_mod
from policy.sweep import SweepError, load_spec, run_sweep
from policy.table import aggregate, load_evals
from uavlink.cli import main as uavlink_main


def write_spec(tmp_path, grid="lr = [1e-3, 2e-3]", extra="", steps=800):
    path = tmp_path / "sweep.toml"
    path.write_text(
        textwrap.dedent(f"""
        name = "tiny"
        presets = ["ours"]
        steps = {steps}
        seeds = [1]
        episodes = 1
        out = "{tmp_path / "out"}"
        {extra}
        [world]
        num_uavs = 2
        num_nodes = 3
        [fixed]
        num_envs = 8
        num_steps = 100
        num_minibatches = 2
        [grid]
        {grid}
    """)
    )
    return path


def test_two_trial_grid_runs_in_process_and_lands_as_eval_jsons(tmp_path, capsys):
    spec = load_spec(write_spec(tmp_path))
    assert [t.name for t in spec.trials()] == ["ours_lr0.001_s1", "ours_lr0.002_s1"]
    out = run_sweep(spec, engine="inprocess", progress=False)
    assert out["engine"] == "inprocess" and out["failed"] == []
    evals = sorted((spec.root / "evals").glob("*_eval.json"))
    assert [p.name for p in evals] == ["ours_lr0.001_s1_eval.json", "ours_lr0.002_s1_eval.json"]
    rows = aggregate(load_evals(evals))  # the files `uavlink table` reads
    # labelled by what differs from the preset (whose lr is 2e-3)
    assert len(rows) == 2
    assert {r.preset for r in rows} == {
        "ours (lr=0.001, num_envs=8, num_minibatches=2, num_steps=100)",
        "ours (num_envs=8, num_minibatches=2, num_steps=100)",
    }
    assert json.loads((spec.root / "sweep.json").read_text())["trials"][0]["ok"]
    # a second run finds both trials evaluated and runs nothing
    again = run_sweep(spec, engine="inprocess", progress=False)
    assert all(t.get("cached") for t in again["trials"])
    assert uavlink_main(["sweep", str(spec_path := write_spec(tmp_path)), "--engine", "inprocess", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert spec_path.exists() and len(data["trials"]) == 2


def test_a_failed_trial_is_reported_and_the_others_run(tmp_path, monkeypatch, capsys):
    import policy.ppo

    real = policy.ppo.train

    def flaky(cfg, resume=None):
        if cfg.lr == 1e-3:
            raise RuntimeError("boom in trial")
        return real(cfg, resume)

    monkeypatch.setattr(policy.ppo, "train", flaky)
    rc = uavlink_main(["sweep", str(write_spec(tmp_path)), "--engine", "inprocess"])
    cap = capsys.readouterr()
    assert rc == 1
    assert "trial ours_lr0.001_s1 failed: RuntimeError: boom in trial" in cap.err
    data = json.loads((tmp_path / "out" / "tiny" / "sweep.json").read_text())
    assert data["failed"] == ["ours_lr0.001_s1"]
    assert [t["ok"] for t in data["trials"]] == [False, True]
    assert (tmp_path / "out" / "tiny" / "evals" / "ours_lr0.002_s1_eval.json").is_file()


def test_a_stopped_trial_continues_from_its_checkpoint_and_a_changed_one_is_refused(tmp_path, monkeypatch):
    import policy.ppo
    from policy.interrupt import StopRequest

    class StopAfterOneUpdate(StopRequest):  # what Ctrl-C does: finish the update, save, stop
        def __init__(self) -> None:
            super().__init__()
            self.requested = True

    path = write_spec(tmp_path, grid="lr = [1e-3]", steps=1600)  # 2 updates of 800 env steps
    spec = load_spec(path)
    run_csv = spec.root / "runs" / "ours_lr0.001_s1" / "progress.csv"
    monkeypatch.setattr(policy.ppo, "StopRequest", StopAfterOneUpdate)
    out = run_sweep(spec, engine="inprocess", progress=False)
    assert out["failed"] == ["ours_lr0.001_s1"]
    assert "stopped at step 800 of 1600; run the sweep again" in out["trials"][0]["error"]
    assert not list((spec.root / "evals").glob("*.json"))  # a part-trained trial is not marked done
    monkeypatch.undo()

    out = run_sweep(spec, engine="inprocess", progress=False)
    assert out["failed"] == [] and out["trials"][0]["resumed_from_step"] == 800
    updates = [r.split(",")[1] for r in run_csv.read_text().splitlines()[1:]]
    assert updates == ["1", "2"]  # one run, continued, not restarted

    # the same trial name with other settings: refused, not mixed into the old run
    path.write_text(path.read_text().replace("num_minibatches = 2", "num_minibatches = 4"))
    (spec.root / "evals" / "ours_lr0.001_s1_eval.json").unlink()
    out = run_sweep(load_spec(path), engine="inprocess", progress=False)
    err = out["trials"][0]["error"]
    assert "holds a run of other settings (" in err and "num_minibatches 2 there, 4 here" in err
    assert "--force" in err
    out = run_sweep(load_spec(path), engine="inprocess", progress=False, force=True)
    assert out["failed"] == [] and "resumed_from_step" not in out["trials"][0]
    rows = run_csv.read_text().splitlines()
    assert [r.split(",")[1] for r in rows[1:]] == ["1", "2"] and rows[0].startswith("global_step")


def test_listed_points_replace_the_product_of_the_grid(tmp_path):
    # one knob at a time from a winner: two points, not the four of a 2 x 2 product
    path = write_spec(tmp_path, grid="", extra="[[points]]\nent_coef = 0.0\n[[points]]\nlog_std_max = 0.25\n")
    trials = load_spec(path).trials()
    assert [t.name for t in trials] == ["ours_ent_coef0_s1", "ours_log_std_max0.25_s1"]
    assert trials[0].overrides["ent_coef"] == 0.0 and "log_std_max" not in trials[0].overrides
    assert trials[1].overrides["log_std_max"] == 0.25 and "ent_coef" not in trials[1].overrides
    assert trials[1].overrides["num_minibatches"] == 2  # [fixed] still applies


@pytest.mark.parametrize(
    "grid,extra,match",
    [
        ("lr = [1e-3]", "[[points]]\nent_coef = 0.0\n", r"give \[grid\] or \[\[points\]\], not both"),
        ("", "[[points]]\nent_coef = 0.0\n[[points]]\nent_coef = 0.0\n", r"\[\[points\]\] has duplicates"),
        ("", "[[points]]\nnum_minibatches = 4\n", r"appear in both \[fixed\] and"),
        ("", "[[points]]\nseed = 3\n", r"set by the sweep itself"),
        ("lr = [-1.0]", "", r"trial ours_lr-1_s1: TrainConfig.lr must be > 0"),
        ("bogus = [1]", "", r"trial ours_bogus1_s1"),
        ("seed = [1, 2]", "", r"set by the sweep itself"),
        ("lr = 3", "", r"\[grid\] lr must be a non-empty list"),
        ("lr = [1e-3]", "colour = 1", r"unknown key\(s\) \['colour'\]"),
        (
            "lr = [1e-3]",
            "steps900",
            r"trial ours_lr0.001_s1: steps 900 is not a whole number of updates of 800 env "
            r"steps; use 800 or 1600",
        ),
    ],
)
def test_bad_sweep_files_get_one_clear_error(tmp_path, grid, extra, match, capsys):
    steps = 800
    if extra.startswith("steps"):
        steps, extra = int(extra[5:]), ""
    path = write_spec(tmp_path, grid=grid, extra=extra, steps=steps)
    with pytest.raises(SweepError, match=match):
        load_spec(path)
    assert uavlink_main(["sweep", str(path)]) == 2
    assert capsys.readouterr().err.startswith("uavlink sweep: ")
    assert uavlink_main(["sweep", str(tmp_path / "missing.toml")]) == 2


@pytest.mark.skipif(not sweep_mod.ray_available(), reason="Ray is the optional extra '.[sweep]'")
def test_two_trial_grid_runs_on_a_local_ray(tmp_path):
    import ray

    spec = load_spec(write_spec(tmp_path))
    try:
        out = run_sweep(spec, engine="ray", max_concurrent=2, progress=False)
    finally:
        ray.shutdown()
    assert out["engine"] == "ray" and out["failed"] == []
    assert sorted(p.name for p in (spec.root / "evals").glob("*_eval.json")) == [
        "ours_lr0.001_s1_eval.json",
        "ours_lr0.002_s1_eval.json",
    ]
    assert all(t["ok"] and not t.get("cached") for t in out["trials"])
