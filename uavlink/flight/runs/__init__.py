"""Tools over a run directory after (or without) a flight: summary, replay, merge, traces, playback.

Runs in the user's process (``uavlink replay``, ``uavlink merge``, ``uavlink animate``) and in the
launcher at the end of a run. Reads files only; no sockets.

May import: :mod:`uavlink.flight.protocol`, :mod:`uavlink.flight.mission`, :mod:`uavlink.flight.agent.decision`
(replay re-decides every step), :mod:`uavlink.flight.agent.link` (MAVLink names), :mod:`uavlink.world`
and :mod:`uavlink.env.render` (figures). Never :mod:`uavlink.flight.host` or ``policy``.
"""
