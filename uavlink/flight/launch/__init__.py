"""The launcher (``uavlink launch``): plans a run, starts the host and agent processes, supervises, finishes.

Runs in the launcher process, the parent of the host and agent processes. It writes the run plan
(``run.json``) that the children read, hands each child its keys on a pipe, and summarises the run.

May import: :mod:`uavlink.flight.protocol`, :mod:`uavlink.flight.mission`, :mod:`uavlink.flight.runs`
(the summary), and :mod:`uavlink.flight.agent.decision` (to check the actor before starting anything).
Never :mod:`uavlink.flight.host` or the live agent modules: the children run those.
"""
