"""Gymnasium registration of DroneConnect (imported by ``uavlink/__init__``).

Two ids: ``DroneConnect-v0`` (after ``import uavlink``) and
``uavlink/DroneConnect-v0`` (gymnasium imports ``uavlink`` itself for it).
Both have a native vector entry point, so
``gymnasium.make_vec("DroneConnect-v0", num_envs=B, vectorization_mode="vector_entry_point")``
builds a :class:`~uavlink.env.vector_env.DroneConnectVectorEnv`.
"""

from __future__ import annotations

ENV_IDS = ("DroneConnect-v0", "uavlink/DroneConnect-v0")


def register_envs() -> None:
    from gymnasium.envs.registration import register, registry

    for env_id in ENV_IDS:
        if env_id in registry:
            continue
        register(
            id=env_id,
            entry_point="uavlink.env.gym_env:DroneConnectEnv",
            vector_entry_point="uavlink.env.vector_env:DroneConnectVectorEnv",
        )
