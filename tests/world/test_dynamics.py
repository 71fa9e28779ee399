"""UAV point-mass dynamics (walls, speed and force clipping) and node mobility (design.md#world)."""

import numpy as np
import pytest

from uavlink.world import WorldParams, initial_state, step
from uavlink.world.dynamics import uav_step

P = WorldParams()  # dt = 0.1 s, m = 1 kg, F_max = 5 N, v_max = 10 m/s, area 100 m


def _uav(pos, vel, force, p=P):
    def f(x):
        return np.asarray(x, dtype=np.float64)[None]

    new_pos, new_vel = uav_step(f(pos), f(vel), f(force), p)
    return new_pos[0], new_vel[0]


def test_force_is_clipped_to_the_box():
    # From rest, F = (100, -100) N is clipped to (5, -5): v = F/m dt = (0.5, -0.5) m/s, p += v dt.
    pos, vel = _uav([[50.0, 50.0]], [[0.0, 0.0]], [[100.0, -100.0]])
    np.testing.assert_allclose(vel, [[0.5, -0.5]], atol=1e-12)
    np.testing.assert_allclose(pos, [[50.05, 49.95]], atol=1e-12)


def test_speed_is_clipped_to_v_max_keeping_direction():
    # v = (10, 0) + (5, 0) * 0.1 = (10.5, 0) -> clipped to 10 m/s east.
    pos, vel = _uav([[50.0, 50.0]], [[10.0, 0.0]], [[5.0, 0.0]])
    np.testing.assert_allclose(vel, [[10.0, 0.0]], atol=1e-12)
    np.testing.assert_allclose(pos, [[51.0, 50.0]], atol=1e-12)
    # v = (8, 6) + (5, 5) * 0.1 = (8.5, 6.5), |v| = 10.70 -> scaled to 10 m/s along (8.5, 6.5).
    _, vel = _uav([[50.0, 50.0]], [[8.0, 6.0]], [[5.0, 5.0]])
    np.testing.assert_allclose(vel, [[8.5, 6.5]] / np.hypot(8.5, 6.5) * 10.0, atol=1e-12)


def test_speed_never_exceeds_v_max():
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 100, (256, 5, 2))
    vel = rng.uniform(-12, 12, (256, 5, 2))
    force = rng.uniform(-50, 50, (256, 5, 2))
    new_pos, new_vel = uav_step(pos, vel, force, P)
    assert np.all(np.linalg.norm(new_vel, axis=-1) <= 10.0 + 1e-9)
    assert np.all((new_pos >= 0.0) & (new_pos <= 100.0))


@pytest.mark.parametrize(
    "pos, vel, want_pos, want_vel",
    [
        # Flying west into x = 0: p = 0.2 - 5 * 0.1 = -0.3 -> clamped to 0, v_x zeroed, v_y kept.
        ([0.2, 50.0], [-5.0, 3.0], [0.0, 50.3], [0.0, 3.0]),
        # Flying north into y = 100.
        ([40.0, 99.9], [2.0, 5.0], [40.2, 100.0], [2.0, 0.0]),
        # Into the south-east corner: both components zeroed.
        ([99.95, 0.05], [4.0, -4.0], [100.0, 0.0], [0.0, 0.0]),
        # Moving away from a wall it touches: nothing zeroed.
        ([0.0, 50.0], [5.0, 0.0], [0.5, 50.0], [5.0, 0.0]),
    ],
)
def test_walls_clamp_position_and_zero_velocity_into_the_wall(pos, vel, want_pos, want_vel):
    new_pos, new_vel = _uav([pos], [vel], [[0.0, 0.0]])
    np.testing.assert_allclose(new_pos, [want_pos], atol=1e-12)
    np.testing.assert_allclose(new_vel, [want_vel], atol=1e-12)


def test_nodes_follow_random_waypoints_inside_the_area():
    p = WorldParams(num_uavs=1, num_nodes=8)
    s = initial_state(np.arange(32, dtype=np.int64), p, np.float64)
    force = np.zeros((32, 1, 2))
    first_wp = s.node_wp_m.copy()
    for _ in range(600):
        prev = s.node_pos_m
        s, _, _ = step(s, force, p)
        moved = np.linalg.norm(s.node_pos_m - prev, axis=-1)
        # Each node moves at most its leg speed (<= 2 m/s) times dt, and never pauses.
        assert np.all(moved <= 2.0 * 0.1 + 1e-9)
        assert np.all(moved > 0.0)
        assert np.all((s.node_pos_m >= 0.0) & (s.node_pos_m <= 100.0))
        assert np.all((s.node_speed_m_s >= 0.5) & (s.node_speed_m_s <= 2.0))
    # In 60 s at >= 0.5 m/s many nodes have reached their first waypoint and drawn a new one.
    assert np.mean(np.any(s.node_wp_m != first_wp, axis=-1)) > 0.3
