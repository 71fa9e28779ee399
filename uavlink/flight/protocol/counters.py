"""The base of the flight stack's counter records: integer fields, reported and summed field by field.

The mesh receivers and the radio (:class:`~uavlink.flight.protocol.mesh.MeshCounters`) and the
control plane (:class:`~uavlink.flight.protocol.control.ControlCounters`) count every datagram under
one field per fate; each process writes them with ``as_dict`` and the launcher sums them with ``add``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import TypeVar

C = TypeVar("C", bound="Counters")


@dataclass
class Counters:
    """A record of integer counters (subclasses declare the fields, each ``int = 0``)."""

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def add(self: C, other: C) -> None:
        """Add ``other``'s counts to these, field by field (both of one class)."""
        if type(other) is not type(self):
            raise TypeError(f"cannot add {type(other).__name__} to {type(self).__name__}")
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))
