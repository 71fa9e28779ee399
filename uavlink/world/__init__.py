"""The DroneConnect world, written once: parameters, channel, dynamics,
coverage metrics, observation encoding and frames. Pure functions over
numpy or torch arrays with leading batch dimensions."""

from .core import WorldState, comm_graph, global_state, initial_state, observe, step, step_nodes
from .metrics import CoverageStats, coverage_stats, uav_node_distance_m
from .observation import GLOBAL_NODE_DIM, GLOBAL_UAV_DIM, NODE_DIM, SELF_DIM, UAV_DIM, Observation
from .params import COMM_MODES, OBS_MODES, OBS_PROFILES, ChannelParams, WorldParams
from .rng import scenario_key

__all__ = [
    "ChannelParams",
    "WorldParams",
    "COMM_MODES",
    "OBS_MODES",
    "OBS_PROFILES",
    "WorldState",
    "initial_state",
    "step",
    "observe",
    "comm_graph",
    "global_state",
    "step_nodes",
    "Observation",
    "SELF_DIM",
    "NODE_DIM",
    "UAV_DIM",
    "GLOBAL_UAV_DIM",
    "GLOBAL_NODE_DIM",
    "CoverageStats",
    "coverage_stats",
    "uav_node_distance_m",
    "scenario_key",
]
