"""The UDP port layout of a flight: one function, used by the host, the agents, the launcher and the tools.

Without a base the vehicles follow PX4 SITL (MAVLink to the companion on 14540 + i, from it on
14580 + i); with ``--port-base P`` every port moves::

    vehicle i, MAVLink out (the sim sends)   P + i           default 14540 + i
    vehicle i, MAVLink in (the sim listens)  P + 1000 + i    default 14580 + i
    host: radio and control plane            P + 2000        default 15000
    agent i, mesh and control in             P + 2100 + i    default 15100 + i

So a launch of M agents binds ports P .. P + 2100 + M - 1.
"""

from __future__ import annotations

from dataclasses import dataclass

MAV_LISTEN_OFFSET = 1000
HOST_OFFSET = 2000
MESH_OFFSET = 2100
MAX_UAVS = 300
"""The most agents a ``--port-base`` must leave room for above P + 2100 (missions stay well below)."""
LAYOUT_TEXT = "vehicles P.. and P+1000.., host P+2000, mesh P+2100.."
"""The layout in the words the launcher's messages and help use."""


@dataclass(frozen=True)
class Ports:
    """The ports of one flight (see the module docstring)."""

    mav_remote: int = 14540
    mav_listen: int = 14580
    host: int = 15000
    mesh: int = 15100

    def vehicle_out(self, i: int) -> int:
        return self.mav_remote + i

    def vehicle_in(self, i: int) -> int:
        return self.mav_listen + i

    def agent_mesh(self, i: int) -> int:
        return self.mesh + i

    def highest(self, num_uavs: int) -> int:
        """The highest port a flight of ``num_uavs`` agents binds."""
        return max(self.mav_listen, self.mesh) + num_uavs - 1


def port_layout(base: int | None = None) -> Ports:
    """The ports of a flight: PX4 SITL's defaults, or every port moved to ``base`` (the one layout)."""
    if base is None:
        return Ports()
    return Ports(base, base + MAV_LISTEN_OFFSET, base + HOST_OFFSET, base + MESH_OFFSET)


PORT_BASE_MAX = 65535 - MESH_OFFSET - MAX_UAVS
"""The highest ``--port-base`` that leaves room for MAX_UAVS agents' mesh ports."""


def check_port_base(base: int | None) -> str | None:
    """The problem with a ``--port-base`` in one line, or None."""
    if base is not None and not 1024 <= base <= PORT_BASE_MAX:
        return (
            f"--port-base must be in 1024..{PORT_BASE_MAX} (the launch uses PORT .. PORT+{MESH_OFFSET}+M), got {base}"
        )
    return None
