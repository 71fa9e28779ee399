"""Developer tools over the whole flight stack: the protocol fuzzer and the flight benchmarks.

Runs in the user's process (``uavlink fuzz``, ``uavlink bench flight``); it starts launches, hosts and
agents as child processes like the launcher does.

May import: everything in :mod:`uavlink.flight`. Nothing in :mod:`uavlink.flight` imports it.
"""
