"""uavlink: DroneConnect world, env adapters and the MAVLink flight stack."""

__version__ = "0.1.0"

# Register DroneConnect-v0 and uavlink/DroneConnect-v0 with gymnasium (no env module is imported here).
from .env.registration import register_envs as _register_envs  # noqa: E402

_register_envs()
