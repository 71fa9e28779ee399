"""autopilot_sim: a lightweight MAVLink vehicle simulator that MAVSDK, pymavlink
and MAVProxy accept as a PX4 (or ArduCopter) autopilot.

Layers (protocol logic never owns a socket):

* :mod:`autopilot_sim.params`  -- typed configs and the PX4-named parameter table
* :mod:`autopilot_sim.model`   -- the point-mass model (pure, stepped with dt)
* :mod:`autopilot_sim.modes`   -- PX4 / ArduCopter mode tables
* :mod:`autopilot_sim.vehicle` -- one vehicle (bytes + sim time in, frames out), wiring PX4-style modules:
  :mod:`~autopilot_sim.commander` (arming, modes, failsafes), :mod:`~autopilot_sim.receiver` (commands,
  params, setpoints), :mod:`~autopilot_sim.streams` (telemetry), :mod:`~autopilot_sim.signing` (MAVLink 2
  signature check), :mod:`~autopilot_sim.outbox` (the encoder), :mod:`~autopilot_sim.frames` (pre-built
  telemetry framing), :mod:`~autopilot_sim.counters`
* :mod:`autopilot_sim.tlog`    -- MAVProxy-format tlog writer
* :mod:`autopilot_sim.udp`, :mod:`autopilot_sim.server` -- UDP endpoints and the run loop
* :mod:`autopilot_sim.link_faults`, :mod:`autopilot_sim.link_layer` -- the seeded link fault model (loss,
  latency, duplicates, reordering) and the vehicles' fault pipes between their endpoints and the vehicles
* :mod:`autopilot_sim.cli`, :mod:`autopilot_sim.bench`  -- command line and benchmark
"""

from .params import PARAM_SPECS, SimConfig, VehicleConfig
from .server import AutopilotSim
from .tlog import TlogWriter
from .vehicle import Counters, Vehicle, VehicleTruth, geodetic_to_ned, ned_to_geodetic

__all__ = [
    "AutopilotSim",
    "SimConfig",
    "VehicleConfig",
    "PARAM_SPECS",
    "Vehicle",
    "VehicleTruth",
    "Counters",
    "TlogWriter",
    "ned_to_geodetic",
    "geodetic_to_ned",
]
