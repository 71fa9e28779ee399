"""The flight-stack world's sensing feed: each agent's tick holds the nodes and the other UAVs it senses
(design.md#observation-and-messages: within r_s under PO, all under FO; never itself, never a vehicle that is down), from true states."""

import dataclasses

import numpy as np
import pytest

from uavlink.flight.host.world_feed import Truth, WorldCore
from uavlink.flight.mission.model import DEFAULT_MISSION, load_mission
from uavlink.world.frames import env_to_ned


def _truths(xy, alive=None):
    out = []
    for i, (x, y) in enumerate(xy):
        n, e, d = env_to_ned(np.asarray([x, y], np.float64), 20.0, 100.0)
        out.append(
            Truth(
                (float(n), float(e), float(d)),
                (0.5 * i, -0.25 * i, 0.0),
                "OFFBOARD",
                True,
                True if alive is None else alive[i],
            )
        )
    return out


@pytest.mark.parametrize("obs", ["po", "fo"])
def test_ticks_carry_the_sensed_uavs(obs):
    mission = load_mission(DEFAULT_MISSION)
    mission = dataclasses.replace(mission, obs=obs, obs_profile="sensed")
    w = WorldCore(mission)
    w.phase, w.step = "mission", 0
    xy = [(10.0, 10.0), (30.0, 10.0), (90.0, 90.0), (10.0, 35.0), (50.0, 50.0)]
    out = w.on_period(1.0, _truths(xy, alive=[True, True, True, False, True]))
    t0 = out.ticks[0]
    if obs == "po":
        # UAV 1 is 20 m away, 3 is 25 m away but its vehicle is down, 4 is 56 m away, 2 far away
        assert t0.uav_idx.tolist() == [1]
    else:
        assert t0.uav_idx.tolist() == [1, 2, 4]
    np.testing.assert_allclose(t0.uav_pos[0], xy[1], atol=1e-4)
    np.testing.assert_allclose(t0.uav_vel[0], [-0.25, 0.5], atol=1e-6)  # NED (0.5, -0.25) -> env (east, north)
    assert all(i not in out.ticks[i].uav_idx for i in out.ticks)


@pytest.mark.parametrize("obs", ["po", "fo"])
def test_the_paper_profile_feeds_no_uavs_but_the_same_nodes(obs):
    """Under 'paper' the other UAVs reach an agent only through messages: its tick holds no UAV, and the
    nodes it senses are those of the 'sensed' feed."""
    xy = [(10.0, 10.0), (30.0, 10.0), (90.0, 90.0), (10.0, 35.0), (50.0, 50.0)]
    ticks = {}
    for profile in ("paper", "sensed"):
        w = WorldCore(dataclasses.replace(load_mission(DEFAULT_MISSION), obs=obs, obs_profile=profile))
        w.phase, w.step = "mission", 0
        ticks[profile] = w.on_period(1.0, _truths(xy)).ticks
    for i, t in ticks["paper"].items():
        assert t.uav_idx.size == 0 and t.uav_pos.shape == (0, 2)
        assert t.node_idx.tolist() == ticks["sensed"][i].node_idx.tolist()
    assert ticks["sensed"][0].uav_idx.size > 0  # the same positions do sense UAVs under 'sensed'
