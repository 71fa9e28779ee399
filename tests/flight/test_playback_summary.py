"""Seeing a run: `uavlink animate RUN_DIR` and `animate CHECKPOINT` write GIFs, and the
summary figure has the map plus coverage over time (flight against env, failsafes and events marked).
The run directory here is written by hand (the real flights are in test_flight_traces.py)."""

import json

import numpy as np
import pytest
from PIL import Image

from uavlink.cli import main
from uavlink.flight.mission.model import MISSIONS_DIR, load_mission
from uavlink.flight.runs.playback import load_playback
from uavlink.flight.runs.summary import summary_figure

STEPS = 100


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    (out / "mission.toml").write_text((MISSIONS_DIR / "agent_failure.toml").read_text())
    rng = np.random.default_rng(0)
    world, deliveries = [], []
    for k in range(STEPS + 1):
        uav = (20 + 60 * rng.random((5, 2))).tolist()
        modes = ["OFFBOARD"] * 5 if k < 90 else ["OFFBOARD", "OFFBOARD", "AUTO.LOITER", "OFFBOARD", "OFFBOARD"]
        world.append(
            {
                "t": 10.0 + 0.1 * k,
                "phase": "mission",
                "step": k,
                "uav_xy": uav,
                "uav_alt": [20.0] * 5,
                "modes": modes,
                "alive": [True] * 5,
                "node_xy": (100 * rng.random((10, 2))).tolist(),
                "covered": [j < k % 4 for j in range(10)],
                "coverage": (k % 4) / 10,
            }
        )
        deliveries.append(
            {
                "step": k,
                "round": 0,
                "sender": 0,
                "receivers": [1, 2, 3, 4],
                "snr_db": [20.0, 5.0, 5.0, 5.0],
                "outcome": ["delivered", "dropped_snr", "dropped_snr", "dropped_snr"],
            }
        )
    (out / "world.jsonl").write_text("".join(json.dumps(r) + "\n" for r in world))
    (out / "deliveries.jsonl").write_text("".join(json.dumps(r) + "\n" for r in deliveries))
    flight = [r["coverage"] for r in world[1:]]
    (out / "summary.json").write_text(
        json.dumps(
            {
                "coverage_per_step": flight,
                "coverage_mean": float(np.mean(flight)),
                "env_reference": {"coverage_mean": 0.2, "coverage_per_step": [0.2] * STEPS},
                "failsafes": [{"uav": 2, "t": 19.0, "step": 90, "mode": "AUTO.LOITER"}],
            }
        )
    )
    return out


def test_playback_reads_positions_and_delivered_links(run_dir):
    run = load_playback(run_dir)
    assert len(run.scenes) == STEPS + 1 and run.params.num_uavs == 5
    sc = run.scenes[7]
    assert sc.adjacency[0, 1] and sc.adjacency[1, 0] and sc.adjacency.sum() == 2  # only the delivered pair
    assert sc.snr_db[0, 1] == 20.0 and sc.coverage == pytest.approx(0.3)
    assert run.failsafes[0]["uav"] == 2


def test_animate_run_dir_writes_a_gif_of_the_flight(run_dir, tmp_path, capsys):
    gif, png = tmp_path / "run.gif", tmp_path / "last.png"
    assert (
        main(["animate", str(run_dir), "--out", str(gif), "--stride", "10", "--snapshot", str(png), "--no-progress"])
        == 0
    )
    with Image.open(gif) as im:
        assert im.n_frames == 11  # steps 0, 10, ..., 100
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert f"{STEPS + 1} steps" in capsys.readouterr().out


def test_animate_refuses_what_it_cannot_play(run_dir, tmp_path, capsys):
    assert main(["animate", str(run_dir), "--num-uavs", "3", "--out", str(tmp_path / "a.gif")]) == 2
    assert "do not apply to a run directory" in capsys.readouterr().err
    assert main(["animate", str(tmp_path / "nothing"), "--out", str(tmp_path / "a.gif")]) == 2
    assert "no such checkpoint file or run directory" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["animate", str(tmp_path / "empty"), "--out", str(tmp_path / "a.gif")]) == 2
    assert "not a run directory" in capsys.readouterr().err


def test_animate_checkpoint_plays_it_through_checkpoint_policy(tmp_path, monkeypatch, capsys):
    import policy.evaluate as ev
    from policy.ppo import train
    from policy.presets import make_config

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
    ckpt = train(cfg).checkpoint
    calls = {"load": 0, "act": 0}
    real = ev.checkpoint_policy

    def counting(checkpoint, **kw):
        calls["load"] += 1
        fn, world = real(checkpoint, **kw)

        def act(obs):
            calls["act"] += 1
            return fn(obs)

        return act, world

    monkeypatch.setattr(ev, "checkpoint_policy", counting)
    gif, png = tmp_path / "ck.gif", tmp_path / "ck.png"
    assert (
        main(
            [
                "animate",
                str(ckpt),
                "--steps",
                "10",
                "--stride",
                "5",
                "--out",
                str(gif),
                "--snapshot",
                str(png),
                "--no-progress",
            ]
        )
        == 0
    )
    assert calls == {"load": 1, "act": 10}
    with Image.open(gif) as im:
        assert im.n_frames == 3  # steps 0, 5 and 10: the last step is drawn, not the next episode's start
    assert png.is_file() and "over 10 steps" in capsys.readouterr().out


def test_summary_figure_has_the_map_and_coverage_over_time(run_dir):
    fig = summary_figure(run_dir, load_mission(run_dir / "mission.toml"))
    titles = [a.get_title() for a in fig.axes]
    assert titles[0] == "map at the last step (100): coverage 0.00"  # the last step with its own coverage
    cov = next(a for a in fig.axes if a.get_title() == "coverage over time")
    labels = [ln.get_label() for ln in cov.get_lines()]
    assert any(lb.startswith("MAVLink flight (mean 0.150)") for lb in labels)
    assert any(lb.startswith("env reference") for lb in labels)
    assert "failsafe" in labels and "mission event" in labels
    texts = [t.get_text() for t in cov.texts]
    assert "UAV 2 -> LOITER" in texts and "kill_agent uav 2" in texts
    assert "mean coverage 0.150 (env reference 0.200)" in fig._suptitle.get_text()
