"""The mission's ``[link]`` section: faults of the MAVLink links between the vehicles and their agents.

The fault model itself is :mod:`autopilot_sim.link_faults`; this is the mission's view of its settings
(one ``loss`` for both ways, a seed that follows the mission's). Loading and validating the table is
``mission.model``'s, as for every section.
"""

from __future__ import annotations

from dataclasses import dataclass

from autopilot_sim.link_faults import LinkFaults

__all__ = ["LinkSettings"]


@dataclass(frozen=True)
class LinkSettings:
    """Faults of the MAVLink links between the vehicles and their agents (autopilot_sim.link_faults), the
    same for every vehicle, drawn independently per vehicle and direction. Up: agent -> vehicle
    (commands, setpoints); down: vehicle -> agent (telemetry, acks)."""

    loss: float = 0.0
    """Fraction of datagrams dropped each way (unless loss_up / loss_down say otherwise for one way)."""
    loss_up: float | None = None
    """Fraction of agent -> vehicle datagrams dropped (None: ``loss``)."""
    loss_down: float | None = None
    """Fraction of vehicle -> agent datagrams dropped (None: ``loss``)."""
    latency_ms: float = 0.0
    """One-way delay [ms of sim time]."""
    jitter_ms: float = 0.0
    """The delay is uniform in latency_ms +- jitter_ms (never below 0); the link stays first in, first out."""
    duplicate: float = 0.0
    """Fraction of datagrams delivered twice."""
    reorder: float = 0.0
    """Fraction of datagrams held back ``reorder_ms`` longer, so that later ones overtake them."""
    reorder_ms: float = 50.0
    seed: int | None = None
    """Seed of the fault draws; None: the mission's seed."""

    def faults(self, mission_seed: int) -> LinkFaults:
        """The vehicles' fault settings (raises ValueError naming the field if one is out of range)."""
        return LinkFaults(
            loss_up=self.loss if self.loss_up is None else self.loss_up,
            loss_down=self.loss if self.loss_down is None else self.loss_down,
            latency_ms=self.latency_ms,
            jitter_ms=self.jitter_ms,
            duplicate=self.duplicate,
            reorder=self.reorder,
            reorder_ms=self.reorder_ms,
            seed=mission_seed if self.seed is None else self.seed,
        )
