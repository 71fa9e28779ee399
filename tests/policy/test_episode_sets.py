"""Validation and test episodes: `uavlink eval` and `uavlink milp` run the validation episodes (seeds
10000..) unless `--episode-set test` asks for the held-out ones (seeds 20000..); the JSON records which,
and `uavlink table` never puts the two sets in one table."""

import json
from pathlib import Path

import pytest

from policy.evaluate import EPISODE_SETS, EVAL_SEED_BASE, TEST_SEED_BASE, EvalError, episode_seed_base
from policy.table import TableError, aggregate, load_evals
from uavlink.cli import main as uavlink_main

REPO = Path(__file__).resolve().parents[2]
CKPT = REPO / "results" / "ours_5x10_rc_po.pt"


def test_the_sets_and_their_seeds():
    assert (EVAL_SEED_BASE, TEST_SEED_BASE) == (10_000, 20_000)
    assert EPISODE_SETS == {"validation": 10_000, "test": 20_000}
    assert episode_seed_base("test") == 20_000
    with pytest.raises(EvalError, match="episode set"):
        episode_seed_base("train")


def _eval(tmp_path, name, *extra):
    out = tmp_path / f"{name}.json"
    args = ["eval", str(CKPT), "--episodes", "2", "--no-milp", "--no-progress", "--out", str(out), *extra]
    assert uavlink_main(args) == 0
    return out, json.loads(out.read_text())


def test_eval_runs_the_set_it_is_asked_for_and_says_so(tmp_path, capsys):
    vpath, val = _eval(tmp_path, "val")
    tpath, test = _eval(tmp_path, "test", "--episode-set", "test")
    assert (val["episode_set"], val["seed_base"], val["seeds"]) == ("validation", 10_000, [10_000, 10_001])
    assert (test["episode_set"], test["seed_base"], test["seeds"]) == ("test", 20_000, [20_000, 20_001])
    assert val["coverage_mean"] != test["coverage_mean"]  # other episodes, other numbers
    assert val["obs_profile"] == "sensed" and val["trained"]["obs_profile"] == "sensed"
    assert "test episodes" in capsys.readouterr().out
    # one table, one set: the two together are refused, each alone is tabled
    with pytest.raises(TableError, match="one episode set"):
        aggregate(load_evals([vpath, tpath]))
    assert uavlink_main(["table", str(vpath), str(tpath)]) == 2
    assert "validation" in capsys.readouterr().err
    assert [r.episode_set for r in aggregate(load_evals([tpath]))] == ["test"]
    # an eval JSON written before the field existed is placed by its first seed
    old = json.loads(vpath.read_text())
    del old["episode_set"], old["seed_base"]
    (tmp_path / "old.json").write_text(json.dumps(old))
    assert aggregate(load_evals([tmp_path / "old.json"]))[0].episode_set == "validation"
    with pytest.raises(TableError, match="one episode set"):
        aggregate(load_evals([tmp_path / "old.json", tpath]))


def test_milp_and_the_reference_controllers_take_the_set(tmp_path, capsys):
    args = ["milp", "--num-uavs", "2", "--num-nodes", "3", "--episodes", "1", "--no-cache", "--no-progress"]
    for name, base in (("validation", 10_000), ("test", 20_000)):
        assert uavlink_main([*args, "--episode-set", name, "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        assert (out["episode_set"], out["seed_base"], out["seeds"]) == (name, base, [base, base])
    ref = tmp_path / "greedy.json"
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
            "2",
            "--no-milp",
            "--no-progress",
            "--episode-set",
            "test",
            "--out",
            str(ref),
        ]
    )
    assert rc == 0 and json.loads(ref.read_text())["seeds"] == [20_000, 20_001]
    with pytest.raises(SystemExit) as exc:
        uavlink_main([*args, "--episode-set", "train"])
    assert exc.value.code == 2 and "invalid choice" in capsys.readouterr().err
