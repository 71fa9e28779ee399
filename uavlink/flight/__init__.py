"""The MAVLink flight stack: the trained actor flies autopilot_sim (or PX4) vehicles over an emulated radio.

Each subpackage is named for the process that runs it (see docs/explanation/architecture.md):
:mod:`~uavlink.flight.protocol` (what processes say to each other), :mod:`~uavlink.flight.mission`
(the mission file), :mod:`~uavlink.flight.host` (the host process), :mod:`~uavlink.flight.agent` (the agent
processes), :mod:`~uavlink.flight.launch` (the launcher), :mod:`~uavlink.flight.runs` (tools over a run
directory) and :mod:`~uavlink.flight.tools` (fuzzer, benchmarks).
"""
