"""The agent process (``python -m uavlink.flight.agent``): companion agents that fly one vehicle each.

Runs in the agent processes (one or more agents each, asyncio). An agent talks MAVLink to its vehicle
(pymavlink link or MAVSDK), receives ticks and mesh deliveries from the host, and decides with the
exported actor through the pure decision function (:mod:`uavlink.flight.agent.decision`), which the run
tools share for replay.

May import: :mod:`uavlink.flight.protocol`, :mod:`uavlink.flight.mission`, :mod:`uavlink.world`, torch,
pymavlink/mavsdk, and of ``policy`` only :mod:`policy.actor_file`, which rebuilds the exported actor from
the network definition training uses. Never :mod:`uavlink.flight.host`.
"""
