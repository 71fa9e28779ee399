"""`uavlink animate RUN_DIR` reports the run's one coverage figure, the one in its summary.json."""

import json

import numpy as np

from uavlink.animate import run_coverage
from uavlink.cli import main
from uavlink.flight.mission.model import MISSIONS_DIR

STEPS = 20


def _run_dir(out, summary: bool):
    out.mkdir()
    (out / "mission.toml").write_text((MISSIONS_DIR / "agent_failure.toml").read_text())
    rng = np.random.default_rng(1)
    world = []
    for k in range(STEPS + 1):
        # As the host writes it: the record of the last step T already says phase "done".
        world.append(
            {
                "t": 10.0 + 0.1 * k,
                "phase": "mission" if k < STEPS else "done",
                "step": k,
                "uav_xy": (20 + 60 * rng.random((5, 2))).tolist(),
                "uav_alt": [20.0] * 5,
                "modes": ["OFFBOARD"] * 5,
                "alive": [True] * 5,
                "node_xy": (100 * rng.random((10, 2))).tolist(),
                "covered": [j < k % 5 for j in range(10)],
                "coverage": (k % 5) / 10,
            }
        )
    (out / "world.jsonl").write_text("".join(json.dumps(r) + "\n" for r in world))
    (out / "deliveries.jsonl").write_text("")
    per_step = [r["coverage"] for r in world[1:]]  # the host scores steps 1..T
    if summary:
        (out / "summary.json").write_text(
            json.dumps({"coverage_per_step": per_step, "coverage_mean": float(np.mean(per_step))})
        )
    return out, float(np.mean(per_step)), float(np.mean(per_step[:-1]))


def test_the_animation_prints_the_summary_coverage(tmp_path, capsys):
    run, summary_mean, without_last = _run_dir(tmp_path / "run", summary=True)
    assert f"{summary_mean:.3f}" != f"{without_last:.3f}"  # the two figures this keeps apart
    assert main(["animate", str(run), "--out", str(tmp_path / "a.gif"), "--no-progress"]) == 0
    assert f"mean coverage {summary_mean:.3f}," in capsys.readouterr().out


def test_without_a_summary_the_mean_is_over_the_played_steps(tmp_path):
    from uavlink.flight.runs.playback import load_playback

    run, _, _ = _run_dir(tmp_path / "run", summary=False)
    scenes = load_playback(run).scenes
    assert run_coverage(run, scenes) == float(np.mean([s.coverage for s in scenes if s.step >= 1]))
