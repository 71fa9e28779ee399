"""What the flight processes say to each other, and nothing else: wire formats, keys, authentication, ports.

Runs in every process of a flight (host, agents, launcher, fuzzer): each imports it to encode or check
what it sends and receives. Pure logic, no sockets and no clocks (h11 style): bytes in, typed messages
or typed errors out.

May import: the standard library, numpy and :mod:`uavlink.flight.mission` (the mission's settings). Never
:mod:`uavlink.flight.host`, :mod:`uavlink.flight.agent`, :mod:`uavlink.flight.launch`, torch or ``policy``.
"""
