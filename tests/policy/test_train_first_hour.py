"""The first hour on the training side: thread defaults, `bench train`, whole updates, Ctrl-C, checkpoint kinds."""

import json
import signal
import subprocess
import sys
import time

import pytest

from policy.checkpoint import load_checkpoint
from policy.config import TrainConfig
from uavlink.cli import build_parser

TINY = ["--num-uavs", "2", "--num-nodes", "2", "--num-envs", "8", "--num-steps", "20", "--no-progress"]


def _uavlink(*args, timeout=120, **kw):
    return subprocess.run(
        [sys.executable, "-m", "uavlink", *map(str, args)], capture_output=True, text=True, timeout=timeout, **kw
    )


def test_train_eval_and_milp_default_to_one_torch_thread():
    assert TrainConfig().torch_threads == 1
    parser = build_parser()
    assert parser.parse_args(["eval", "x.pt"]).threads == 1
    assert parser.parse_args(["milp", "--num-uavs", "2", "--num-nodes", "2"]).threads == 1


def test_bench_train_reports_default_against_one_thread():
    r = _uavlink("bench", "train", "--steps", "3200", "--threads", "1", "--json", timeout=240)
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(r.stdout)
    cases = {c["case"]: c for c in res["cases"]}
    assert set(cases) == {"default", "threads=1"}
    assert cases["default"]["threads_arg"] is None and cases["default"]["torch_threads"] == 1
    assert cases["threads=1"]["torch_threads"] == 1
    for c in cases.values():
        assert c["steps_done"] == 3200 and c["env_steps_per_s"] > 0 and c["loadavg_before"] is not None
    assert res["ratio_default_vs_1"] == pytest.approx(
        cases["default"]["env_steps_per_s"] / cases["threads=1"]["env_steps_per_s"]
    )
    assert res["target_ratio"] == 0.8 and isinstance(res["met"], bool)


def test_train_steps_round_up_to_whole_updates_and_say_so(tmp_path):
    r = _uavlink("train", *TINY, "--steps", "1000", "--out", tmp_path, "--run-name", "r", "--json")
    assert r.returncode == 0, r.stderr[-2000:]
    assert "--steps 1000 rounded up to 1120 (7 whole updates of 8 envs x 20 steps = 160)" in r.stderr
    assert json.loads(r.stdout)["global_step"] == 1120


def test_ctrl_c_in_train_saves_a_checkpoint_and_says_where(tmp_path):
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "uavlink",
            "train",
            *TINY,
            "--steps",
            "10000000",
            "--out",
            str(tmp_path),
            "--run-name",
            "r",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    csv = tmp_path / "r" / "progress.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (not csv.is_file() or len(csv.read_text().splitlines()) < 3):
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err[-2000:]
    ckpt = tmp_path / "r" / "checkpoints" / "latest.pt"
    assert f"saved {ckpt}" in err and "--resume" in err
    data = load_checkpoint(ckpt)
    assert data["global_step"] == data["update"] * 160 >= 2 * 160


def test_eval_and_milp_show_progress_on_stderr_only(tmp_path, capsys):
    from policy.ppo import train
    from policy.presets import make_config
    from uavlink.cli import main

    cfg = make_config(
        "ours",
        num_uavs=2,
        num_nodes=3,
        total_steps=160,
        num_envs=8,
        num_steps=20,
        progress=False,
        out_dir=str(tmp_path),
        run_name="tiny",
    )
    ckpt = str(train(cfg).checkpoint)
    assert main(["eval", ckpt, "--episodes", "2", "--no-cache", "--json"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["episodes"] == 2  # stdout: the JSON object only
    assert "rollout (2 episodes)" in err and "MILP bound (alpha=0)" in err
    assert main(["eval", ckpt, "--episodes", "2", "--no-cache", "--no-milp", "--no-progress"]) == 0
    assert "rollout" not in capsys.readouterr().err
    assert main(["milp", "--num-uavs", "2", "--num-nodes", "3", "--episodes", "1", "--no-cache", "--json"]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["episodes"] == 1 and "MILP bound (alpha=0)" in err and "MILP bound (alpha=0.01)" in err


def test_steps_20000_round_up_to_22400_at_the_default_batch(capsys):
    from policy.cli import _whole_updates
    from policy.presets import make_config

    cfg = _whole_updates(make_config("ours", total_steps=20_000), asked=True)
    assert (cfg.total_steps, cfg.num_updates, cfg.batch_size) == (22_400, 7, 3200)
    assert "--steps 20000 rounded up to 22400 (7 whole updates of 64 envs x 50 steps = 3200)" in capsys.readouterr().err
    same = make_config("ours", total_steps=2_000_000)
    assert _whole_updates(same, asked=True) is same and capsys.readouterr().err == ""


def test_bench_train_compare_runs_this_checkout_against_a_revision():
    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
    # two updates of 8 envs x 50 steps per case
    r = _uavlink("bench", "train", "--compare", "HEAD", "--steps", "800", "--num-envs", "8", "--json", timeout=400)
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(r.stdout)
    assert res["ref_commit"] == head
    cases = {c["case"]: c for c in res["cases"]}
    assert set(cases) == {"this threads=1", "HEAD threads=1"}
    assert cases["this threads=1"]["side"] == "this" and cases["HEAD threads=1"]["side"] == "ref"
    for c in cases.values():
        assert c["rc"] == 0 and c["steps_done"] == 800 and c["env_steps_per_s"] > 0 and c["torch_threads"] == 1
    ratio = cases["this threads=1"]["env_steps_per_s"] / cases["HEAD threads=1"]["env_steps_per_s"]
    assert res["ratio_this_vs_ref"]["1"] == pytest.approx(ratio)
    # the revision's processes imported the revision's packages, from the scratch worktree, which is gone
    roots = res["ref_imports"]
    assert "uavlink-bench-compare-" in roots["uavlink"] and "uavlink-bench-compare-" in roots["policy"]
    after = subprocess.run(["git", "worktree", "list"], capture_output=True, text=True, check=True).stdout
    assert "uavlink-bench-compare-" not in after


def test_bench_train_compare_rejects_an_unknown_revision():
    r = _uavlink("bench", "train", "--compare", "no-such-revision-xyz", "--steps", "800", timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1].startswith("uavlink bench train: --compare no-such-revision-xyz: ")
    assert "Traceback" not in r.stderr


def test_bench_train_variant_runs_the_preset_and_the_variant_side_by_side():
    # two updates of 8 envs x 50 steps per case; the variant's values are read back from its run's config
    r = _uavlink(
        "bench", "train", "--variant", "ep1:update_epochs=1,num_minibatches=4", "--set", "num_steps=50",
        "--steps", "800", "--num-envs", "8", "--json", timeout=400,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(r.stdout)
    cases = {c["case"]: c for c in res["cases"]}
    assert set(cases) == {"preset threads=1", "ep1 threads=1"}
    for c in cases.values():
        assert c["rc"] == 0 and c["steps_done"] == 800 and c["env_steps_per_s"] > 0 and c["torch_threads"] == 1
    assert cases["preset threads=1"]["set"] == {"num_steps": 50}
    assert cases["ep1 threads=1"]["set"] == {"num_steps": 50, "update_epochs": 1, "num_minibatches": 4}
    assert res["variants"] == {"ep1": ["update_epochs=1", "num_minibatches=4"]}
    ratio = cases["ep1 threads=1"]["env_steps_per_s"] / cases["preset threads=1"]["env_steps_per_s"]
    assert res["ratio_variant_vs_preset"]["ep1"]["1"] == pytest.approx(ratio)
    assert cases["ep1 threads=1"]["vs_preset"] == pytest.approx(ratio) and cases["preset threads=1"]["vs_preset"] == 1


@pytest.mark.parametrize(
    "args, message",
    [
        (["--variant", "ep1"], "expected LABEL:FIELD=VALUE"),
        (["--variant", "ep1:update_epochs=one"], "'one' is not a valid int"),
        (["--variant", "ep1:no_such_field=1"], "FIELD a TrainConfig field"),
        (["--set", "no_such_field=1"], "FIELD a TrainConfig field"),
        (["--variant", "preset:update_epochs=1"], "not 'preset'"),
        (["--variant", "a:update_epochs=1", "--variant", "a:num_minibatches=4"], "must be distinct"),
        (["--variant", "a:update_epochs=1", "--compare", "HEAD"], "do not combine"),
    ],
)
def test_bench_train_variant_rejects_bad_input_in_one_line(args, message):
    r = _uavlink("bench", "train", *args, "--steps", "800", timeout=60)
    assert r.returncode == 2
    assert message in r.stderr.strip().splitlines()[-1]
    assert "Traceback" not in r.stderr
