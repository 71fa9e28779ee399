"""Telemetry logs in MAVProxy's format: for each frame an 8-byte big-endian
microsecond Unix timestamp, then the raw MAVLink frame.

Timestamps are sim time mapped to an epoch: ``t_unix_us = (epoch_unix_s +
sim_time_s) * 1e6``. The epoch is ``SimConfig.epoch_unix_s`` (default: the
wall clock when the simulation started), so with speed-up 1 the stamps are
close to wall time and with lockstep they are exact sim time.
Both directions go into the same file, as MAVProxy writes them.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterable

__all__ = ["TlogWriter"]

_TS = struct.Struct(">Q")


class TlogWriter:
    """Append frames to a tlog. Buffered; :meth:`flush` and :meth:`close` write it out."""

    def __init__(self, path: str, epoch_unix_s: float, buffer_bytes: int = 1 << 16) -> None:
        self.path = path
        self.epoch_unix_s = float(epoch_unix_s)
        d = os.path.dirname(os.path.abspath(path))
        os.makedirs(d, exist_ok=True)
        self._f: object | None = open(path, "wb", buffering=buffer_bytes)
        self.frames_written = 0

    def write(self, frame: bytes, sim_time_s: float) -> None:
        f = self._f
        if f is None:
            return
        f.write(_TS.pack(int((self.epoch_unix_s + sim_time_s) * 1e6)) + frame)
        self.frames_written += 1

    def write_many(self, frames: Iterable[bytes], sim_time_s: float) -> None:
        f = self._f
        if f is None:
            return
        ts = _TS.pack(int((self.epoch_unix_s + sim_time_s) * 1e6))
        n = 0
        for fr in frames:
            f.write(ts + fr)
            n += 1
        self.frames_written += n

    def flush(self) -> None:
        if self._f is not None:
            self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.flush()
            self._f.close()
            self._f = None

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
