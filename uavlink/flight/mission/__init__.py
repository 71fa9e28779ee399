"""The mission file (TOML): its frozen dataclasses, validation and the catalogue of shipped missions.

Read by every process of a flight (the launcher plans from it; host and agents load the same file).

May import: the standard library, :mod:`uavlink.world.params` and :mod:`autopilot_sim.params`. Nothing
else of :mod:`uavlink.flight`.
"""
