"""`uavlink reproduce`: the committed row files, the profile mapping, the table built from the eval JSONs
beside it, table.md built from table.json only, and the whole pipeline at the --quick budget."""

import json
import math
from pathlib import Path

import pytest

from policy.checkpoint import load_actor, load_checkpoint
from policy.evaluate import TEST_SEED_BASE
from policy.reproduce_report import NOT_RUN, readme_block, recompute_row, table_markdown, table_row
from policy.reproduce_rows import (
    METHODS,
    PROFILES,
    SWEEPS_DIR,
    ReproduceError,
    load_rows,
    paper_value,
    profile_of,
    select,
)
from policy.table import regenerate
from uavlink.cli import main as uavlink_main

REPO = Path(__file__).resolve().parents[2]
PAPER_OUT = REPO / "results" / "paper"

EXPECTED_ROWS = {
    "ours_3x6_uc_fo",
    "ours_3x6_uc_po",
    "ours_3x6_rc_fo",
    "ours_3x6_rc_po",
    "ours_5x10_uc_fo",
    "ours_5x10_uc_po",
    "ours_5x10_rc_fo",
    "ours_5x10_rc_po",
    "nocomm_5x10_rc_po",
    "meanpool_5x10_rc_po",
    "mappo_5x10_rc_fo",
    "mappo_5x10_rc_po",
    "central_3x6_uc_fo",
    "central_5x10_uc_fo",
    "ours_sensed_5x10_rc_po",
    "nocomm_sensed_5x10_rc_po",
    "ours_team_5x10_rc_po",
}


def test_the_profile_of_a_stored_config_today_and_in_the_older_names():
    for p in PROFILES:
        assert profile_of({"obs_profile": p}) == p
    assert profile_of({"uav_entities": False}) == "paper"
    assert profile_of({"uav_entities": True}) == "sensed"
    with pytest.raises(ReproduceError, match="unknown observation profile 'nodes'"):
        profile_of({"obs_profile": "nodes"})


def test_the_committed_rows_are_the_papers_at_its_budget():
    rows = load_rows(SWEEPS_DIR)
    assert {r.name for r in rows} == EXPECTED_ROWS
    for r in rows:
        assert r.spec.steps == 2_000_000 and r.spec.seeds == (1, 2, 3) and r.spec.episodes == 50, r.name
        assert r.method in METHODS
        # central keeps its preset's view (the full-information baseline); every other row names its profile
        assert (r.profile_asked is None) == (r.method == "central"), r.name
    asked = {r.name: r.profile_asked for r in rows}
    assert asked["ours_sensed_5x10_rc_po"] == asked["nocomm_sensed_5x10_rc_po"] == "sensed"
    assert asked["ours_5x10_rc_po"] == "paper"
    team = next(r for r in rows if r.name == "ours_team_5x10_rc_po")
    assert team.spec.fixed["reward_mode"] == "team" and team.variant("paper") == "team reward"
    # the paper's table first (ours first), the extension rows last
    extension = {"ours_sensed_5x10_rc_po", "nocomm_sensed_5x10_rc_po", "ours_team_5x10_rc_po"}
    assert rows[0].name == "ours_3x6_uc_fo" and {r.name for r in rows[-3:]} == extension


def test_rows_are_selected_by_name_or_glob_and_a_bad_name_lists_them():
    rows = load_rows(SWEEPS_DIR)
    assert [r.name for r in select(rows, ["ours_5x10_*"])][:4] == [
        "ours_5x10_uc_fo",
        "ours_5x10_uc_po",
        "ours_5x10_rc_fo",
        "ours_5x10_rc_po",
    ]
    with pytest.raises(ReproduceError, match="matches no row; the rows are: ours_3x6_uc_fo"):
        select(rows, ["ours_9x9"])


def test_a_bad_row_name_is_one_line_on_the_command_line(capsys):
    assert uavlink_main(["reproduce", "--rows", "nosuch", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("uavlink reproduce: --rows 'nosuch' matches no row")


def test_a_row_file_with_a_grid_is_refused(tmp_path):
    (tmp_path / "x.toml").write_text(
        'name = "x"\npresets = ["ours"]\nsteps = 3200\nseeds = [1]\n[world]\nnum_uavs = 2\nnum_nodes = 3\n'
        'comm = "rc"\nobs = "po"\n[grid]\nlr = [1e-3, 2e-3]\n'
    )
    with pytest.raises(ReproduceError, match="one preset and no"):
        load_rows(tmp_path)


def test_the_papers_values_are_looked_up_by_method_and_setting():
    assert paper_value("ours", 5, 10, "rc", "po") == {"mean": 0.76, "std": 0.02}
    assert paper_value("central", 3, 6, "uc", "fo") == {"mean": 0.75, "std": 0.02}  # the paper prints comm "--"
    assert paper_value("milp", 5, 10, None, None) == {"mean": 0.84, "std": None}
    assert paper_value("mappo", 5, 10, "uc", "fo") is None and paper_value("greedy", 5, 10, "rc", "po") is None


def _eval(seed, cov, ratio=0.5):
    return {
        "trained": {"seed": seed, "global_step": 80},
        "coverage_mean": cov,
        "overlap_rate": 0.1,
        "milp_ratio": ratio,
        "milp_bound": cov / ratio,
        "comm_bytes_per_step": 100.0,
    }


def test_a_row_is_the_mean_and_population_std_of_its_seeds():
    r = table_row(
        name="x",
        method="ours",
        profile="paper",
        variant=None,
        world={"num_uavs": 5, "num_nodes": 10, "comm": "rc", "obs": "po"},
        evals=[_eval(1, 0.6), _eval(2, 0.8)],
        eval_paths=["a", "b"],
        checkpoints=["a.pt", "b.pt"],
        paper={"mean": 0.76, "std": 0.02},
    )
    assert r["coverage"] == [0.6, 0.8] and r["seeds"] == [1, 2]
    assert math.isclose(r["coverage_mean"], 0.7) and math.isclose(r["coverage_std"], 0.1)
    md = table_markdown(
        {"rows": [r], "episodes": 2, "episode_set": "test", "seed_base": TEST_SEED_BASE, "steps": 80, "quick": True}
    )
    assert "| Ours | - | paper | 5 | 10 | RC | PO | 1,2 | 0.700 ± 0.100 | 0.76 ± 0.02 | 0.500 |" in md
    assert "toy budget" in md and "not run" not in md
    md = table_markdown(
        {
            "rows": [r],
            "episodes": 2,
            "episode_set": "test",
            "seed_base": TEST_SEED_BASE,
            "steps": 80,
            "quick": False,
            "not_run": ["mappo_5x10_rc_po", "nocomm_5x10_rc_po"],
        }
    )
    assert "2 of the committed rows fewer; not run: mappo_5x10_rc_po, nocomm_5x10_rc_po" in md


def test_the_readme_block_says_the_table_was_not_run_until_it_was(tmp_path):
    assert readme_block(tmp_path / "table.json") == NOT_RUN + "\n"
    doc = "<!-- paper table t/table.json -->\nstale\n<!-- end paper table -->\n"
    assert NOT_RUN in regenerate(doc, tmp_path)


def test_a_failed_run_is_named_and_the_rest_is_still_written(tmp_path, monkeypatch, capsys):
    import policy.ppo

    def broken(cfg, resume=None):
        raise RuntimeError("no training today")

    monkeypatch.setattr(policy.ppo, "train", broken)
    argv = ["reproduce", "--quick", "--engine", "inprocess", "--rows", "ours_3x6_rc_po", "--out", str(tmp_path)]
    assert uavlink_main(argv + ["--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "failed: ours_3x6_rc_po/ours_s1: RuntimeError: no training today" in err
    assert "zero-shot study skipped" in err
    table = json.loads((tmp_path / "table.json").read_text())
    # no learned row, and the references of its world are there (nothing is made up for the failed run)
    assert {r["method"] for r in table["rows"]} == {"milp", "replanner", "greedy"}
    assert len(table["not_run"]) == len(load_rows(SWEEPS_DIR)) - 1 and "ours_3x6_rc_po" not in table["not_run"]
    assert table["studies"] == {"zero_shot": None, "coverage_per_step": None, "snapshots": None}
    assert (tmp_path / "table.md").read_text() == table_markdown(table)


# ------------------------------------------------------------------------------ the pipeline, --quick
@pytest.fixture(scope="module")
def quick_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce") / "quick"
    rc = uavlink_main(["reproduce", "--quick", "--engine", "inprocess", "--out", str(out), "--no-progress"])
    assert rc == 0
    return out


def _outs(quick_out):
    """The quick run, and the committed results/paper when it has been run."""
    return [quick_out] + ([PAPER_OUT] if (PAPER_OUT / "table.json").is_file() else [])


@pytest.mark.slow
@pytest.mark.xdist_group("reproduce_quick")  # one worker runs the module's quick pipeline once
def test_quick_writes_every_file_with_the_table_schema(quick_out, capsys):
    for name in ("table.json", "table.md", "zero_shot.json", "coverage_per_step.json", "snapshots.json"):
        assert (quick_out / name).is_file(), name
    for name in ("zero_shot.png", "coverage_per_step.png", "snapshots.png"):
        assert (quick_out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    table = json.loads((quick_out / "table.json").read_text())
    assert table["quick"] and table["episode_set"] == "test" and table["seed_base"] == TEST_SEED_BASE
    assert table["failed"] == [] and table["not_run"] == [] and table["steps"] == 80 and table["episodes"] == 2
    rows = {r["name"]: r for r in table["rows"]}
    assert EXPECTED_ROWS <= set(rows)
    assert {"milp_3x6", "milp_5x10", "replanner_3x6", "replanner_5x10", "greedy_5x10_po", "greedy_3x6_fo"} <= set(rows)
    keys = {"method", "profile", "num_uavs", "num_nodes", "comm", "obs", "seeds", "coverage", "coverage_mean"}
    keys |= {"coverage_std", "overlap_mean", "ratio_mean", "bytes_per_step", "paper", "checkpoints", "variant"}
    for r in table["rows"]:
        assert keys <= set(r) and r["method"] in METHODS, r["name"]
    for name in EXPECTED_ROWS:
        r = rows[name]
        assert r["profile"] in PROFILES and r["paper"] is not None and len(r["checkpoints"]) == 1
        data = load_checkpoint(quick_out / r["checkpoints"][0])
        assert "optim_actor" not in data and "generator" not in data  # slim, and still an actor
        load_actor(data)
        ev = json.loads((quick_out / r["evals"][0]).read_text())
        assert ev["seeds"][0] == TEST_SEED_BASE and ev["checkpoint"] == r["checkpoints"][0]
    slim = str(quick_out / rows["ours_3x6_rc_po"]["checkpoints"][0])
    assert uavlink_main(["train", "--resume", slim, "--out", str(quick_out / "again"), "--no-progress"]) == 2
    assert "has no optimizer state" in capsys.readouterr().err
    assert rows["ours_sensed_5x10_rc_po"]["variant"] == "sensed" and rows["ours_5x10_rc_po"]["variant"] is None
    assert rows["ours_team_5x10_rc_po"]["variant"] == "team reward"
    assert rows["ours_5x10_rc_po"]["profile"] == "paper" and rows["nocomm_sensed_5x10_rc_po"]["profile"] == "sensed"
    zs = json.loads((quick_out / "zero_shot.json").read_text())
    assert {(r["train"], r["num_uavs"], r["num_nodes"]) for r in zs["rows"]} == {
        (t, 2, n) for t in ("ours_5x10_rc_po", "ours_3x6_rc_po") for n in (4, 10)
    }
    for r in zs["rows"]:
        assert {"coverage_mean", "greedy", "replanner", "trained_here"} <= set(r)
    curves = json.loads((quick_out / "coverage_per_step.json").read_text())["curves"]
    assert [(c["num_uavs"], c["num_nodes"], c["zero_shot"]) for c in curves] == [
        (3, 6, False),
        (3, 10, True),
        (4, 8, True),
        (5, 10, False),
    ]
    assert all(len(c["coverage_per_step"]) == 200 for c in curves)


@pytest.mark.slow
@pytest.mark.xdist_group("reproduce_quick")  # one worker runs the module's quick pipeline once
def test_table_md_is_generated_from_table_json(quick_out):
    for out in _outs(quick_out):
        table = json.loads((out / "table.json").read_text())
        assert (out / "table.md").read_text() == table_markdown(table), out


@pytest.mark.slow
@pytest.mark.xdist_group("reproduce_quick")  # one worker runs the module's quick pipeline once
def test_table_json_is_what_the_eval_jsons_beside_it_give(quick_out):
    for out in _outs(quick_out):
        table = json.loads((out / "table.json").read_text())
        for row in table["rows"]:
            again = recompute_row(out, row)
            assert {k: row[k] for k in again} == again, (out, row["name"])
            assert math.isclose(row["coverage_mean"], sum(row["coverage"]) / len(row["coverage"]))
