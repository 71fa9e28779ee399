"""The full-information re-planner: its controller brakes, and it covers far
more than standing still (it is an oracle with the true node positions)."""

import numpy as np
import pytest

from policy.planner import PlannerConfig, brake_limited_force, rollout_planner
from uavlink.world import WorldParams, core, rng
from uavlink.world.dynamics import uav_step


def test_brake_limited_force_stops_at_target():
    p = WorldParams(num_uavs=1, num_nodes=1)
    pos = np.array([[[10.0, 10.0]]])
    vel = np.zeros_like(pos)
    target = np.array([[[40.0, 30.0]]])
    max_speed = 0.0
    for _ in range(200):
        f = brake_limited_force(pos, vel, target, p)
        assert np.all(np.abs(f) <= p.max_force_n + 1e-9)
        pos, vel = uav_step(pos, vel, f, p)
        max_speed = max(max_speed, float(np.linalg.norm(vel)))
    assert np.linalg.norm(pos - target) < 0.5, pos
    assert np.linalg.norm(vel) < 0.5
    assert max_speed > 5.0  # it really flew, not crept


def test_planner_beats_hovering_on_same_episodes():
    p = WorldParams(num_uavs=3, num_nodes=6, episode_steps=60)
    seeds = [0, 1]
    out = rollout_planner(p, seeds, PlannerConfig(replan_every=5, spacing_m=4.0))
    assert out.coverage_per_step.shape == (2, 60)
    keys = np.asarray([rng.scenario_key(s, 0) for s in seeds], dtype=np.int64)
    state = core.initial_state(keys, p, dtype=np.float64)
    still = []
    for _ in range(60):
        state, stats, _ = core.step(state, np.zeros((2, 3, 2)), p)
        still.append(stats.coverage)
    # Standing still keeps the random-start coverage; the oracle must do clearly better late in the episode.
    assert out.coverage_per_step[:, -20:].mean() > np.mean(still[-20:]) + 0.2
    # The snapshots are the env's nodes: identical to the hovering rollout's (nodes ignore UAVs).
    np.testing.assert_allclose(out.node_snapshots[:, -1], state.node_pos_m)


def test_bad_planner_config():
    with pytest.raises(ValueError, match="replan_every"):
        PlannerConfig(replan_every=0)
    with pytest.raises(ValueError, match="brake_margin"):
        PlannerConfig(brake_margin=1.5)


def test_milp_cli_reports_the_planner_on_the_eval_episodes(capsys, tmp_path):
    """`uavlink milp --planner`: the re-planner's ratio divides by the same bound as the MILP line,
    and its coverage equals rollout_planner on the evaluation seeds (the episodes `uavlink eval` uses)."""
    import json

    from policy.evaluate import EVAL_SEED_BASE
    from uavlink.cli import main as uavlink_main

    rc = uavlink_main(
        [
            "milp",
            "--num-uavs",
            "2",
            "--num-nodes",
            "4",
            "--episodes",
            "2",
            "--planner",
            "--replan-every",
            "10",
            "--json",
            "--cache-dir",
            str(tmp_path / "c"),
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0 and out.count("\n") == 1
    data = json.loads(out)
    pl = data["planner"]
    assert pl["milp_bound"] == pytest.approx(data["alpha0"]["mean_coverage"])
    assert pl["milp_ratio"] == pytest.approx(pl["coverage_mean"] / pl["milp_bound"])
    ref = rollout_planner(
        WorldParams(num_uavs=2, num_nodes=4), [EVAL_SEED_BASE, EVAL_SEED_BASE + 1], PlannerConfig(replan_every=10)
    )
    assert pl["coverage_mean"] == pytest.approx(float(ref.coverage_per_episode.mean()))
    assert pl["coverage_after_5s"] == pytest.approx(float(ref.coverage_per_step[:, 50:].mean()))
    with pytest.raises(SystemExit):
        uavlink_main(["milp", "--num-uavs", "2", "--num-nodes", "4", "--planner", "--replan-every", "0"])


def test_planner_site_choice_is_the_centroid_rule():
    """design.md#milp-reference: each chosen coverage column is placed at the centroid of every grid cell that covers exactly
    that node set, computed here independently from the grid and the coverage discs."""
    from policy.milp import solve_max_coverage

    g = np.random.default_rng(3)
    p = WorldParams(num_uavs=3, num_nodes=8)
    for _ in range(5):
        nodes = g.uniform(0, 100, (8, 2))
        start = g.uniform(0, 100, (3, 2))
        nearest = solve_max_coverage(nodes, 3, p.coverage_radius_m, spacing_m=2.0, uav_xy0=start)
        cent = solve_max_coverage(nodes, 3, p.coverage_radius_m, spacing_m=2.0, uav_xy0=start, placement="centroid")
        assert cent.num_covered == nearest.num_covered  # same optimum, other sites
        xs = np.arange(0.0, 100.0 + 1e-9, 2.0)
        grid = np.stack(np.meshgrid(xs, xs, indexing="ij"), -1).reshape(-1, 2)
        cells_cover = np.linalg.norm(grid[:, None] - nodes[None], axis=-1) <= p.coverage_radius_m + 1e-9
        for site in nearest.sites_xy:
            col = np.linalg.norm(nodes - site, axis=-1) <= p.coverage_radius_m + 1e-9
            if not col.any():
                continue
            same = (cells_cover == col).all(axis=1)
            centroid = grid[same].mean(axis=0)
            # the centroid of the nearest site's column is one of the centroid-rule sites
            assert np.min(np.linalg.norm(cent.sites_xy - centroid, axis=-1)) < 1e-9
    with pytest.raises(ValueError, match="placement"):
        PlannerConfig(placement="middle")
