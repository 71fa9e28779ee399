"""Every bad config raises ValueError naming the field."""

import gymnasium
import pytest

import uavlink  # noqa: F401  (registers DroneConnect-v0)
from uavlink.env.gym_env import DroneConnectEnv
from uavlink.env.pettingzoo_env import DroneConnectParallelEnv
from uavlink.env.vector_env import DroneConnectVectorEnv
from uavlink.world import ChannelParams, WorldParams

BAD = [
    ("num_uavs", 0),
    ("num_uavs", -3),
    ("num_uavs", 2.5),
    ("num_uavs", True),
    ("num_nodes", 0),
    ("episode_steps", 0),
    ("comm", "xx"),
    ("obs", "partial"),
    ("dt_s", 0.0),
    ("dt_s", -0.1),
    ("coverage_radius_m", -1.0),
    ("sensing_radius_m", -30.0),
    ("coverage_radius_m", 0.0),
    ("area_m", float("nan")),
    ("max_force_n", -5.0),
    ("max_speed_m_s", 0.0),
    ("altitude_m", -1.0),
    ("node_speed_min_m_s", 3.0),
    ("uav_mass_kg", float("inf")),
]


@pytest.mark.parametrize("field, value", BAD)
def test_bad_world_params_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        WorldParams(**{field: value})


@pytest.mark.parametrize(
    "field, value", [("shadow_sigma_db", -1.0), ("carrier_hz", 0.0), ("n_ci", -2.0), ("tau_db", float("nan"))]
)
def test_bad_channel_params_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        ChannelParams(**{field: value})


def test_unknown_fields_are_named():
    with pytest.raises(ValueError, match="num_drones"):
        WorldParams.from_dict({"num_drones": 3})
    with pytest.raises(ValueError, match="sigma"):
        WorldParams.from_dict({"channel": {"sigma": 3.0}})


@pytest.mark.parametrize(
    "make",
    [
        lambda **kw: DroneConnectEnv(**kw),
        lambda **kw: gymnasium.make("DroneConnect-v0", **kw),
        lambda **kw: DroneConnectVectorEnv(2, **kw),
        lambda **kw: DroneConnectParallelEnv(**kw),
    ],
)
def test_every_env_rejects_bad_kwargs(make):
    with pytest.raises(ValueError, match="num_drones"):
        make(num_drones=3)
    with pytest.raises(ValueError, match="num_uavs"):
        make(num_uavs=0)
    with pytest.raises(ValueError, match="comm"):
        make(comm="full")
    with pytest.raises(ValueError, match="dt_s"):
        make(dt_s=0)


def test_params_plus_overrides():
    env = DroneConnectVectorEnv(2, params=WorldParams(num_uavs=3), num_nodes=4, channel={"tau_db": 5.0})
    assert (env.params.num_uavs, env.params.num_nodes, env.params.channel.tau_db) == (3, 4, 5.0)
    assert env.params.channel.shadow_sigma_db == 3.56
    with pytest.raises(ValueError, match="render_mode"):
        DroneConnectEnv(render_mode="human")
    with pytest.raises(ValueError, match="num_envs"):
        DroneConnectVectorEnv(0)
