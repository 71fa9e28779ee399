"""The host process (``python -m uavlink.flight.host``): the simulated vehicles, the world feed and the radio.

Runs in the host process, and in its vehicle shard processes (``python -m uavlink.flight.host.shards``).
The world feed scores the flight and sends each agent its tick; the radio decides every mesh delivery
from the true positions.

May import: :mod:`uavlink.flight.protocol`, :mod:`uavlink.flight.mission`, :mod:`uavlink.world` and
:mod:`autopilot_sim`. Never :mod:`uavlink.flight.agent` (the host runs no actor), torch or ``policy``.
"""
