"""Ctrl-C during training: finish the update in progress, save a checkpoint, then stop.

``StopRequest.install()`` replaces the SIGINT handler with one that only
sets ``requested`` (and puts the previous handler back, so a second Ctrl-C
interrupts at once, as usual). The trainer checks the flag after each
update, where its state (weights, optimizers, value norm, generator, step)
is consistent, so the checkpoint it writes resumes like any other.
"""

from __future__ import annotations

import signal
import sys
import threading
from typing import Any


class StopRequest:
    def __init__(self) -> None:
        self.requested = False
        self._previous: Any = None
        self._installed = False

    def install(self) -> StopRequest:
        # signal handlers can only be set from the main thread; elsewhere Ctrl-C keeps its usual meaning
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._on_sigint)
            self._installed = True
        return self

    def _on_sigint(self, _signum: int, _frame: Any) -> None:
        self.requested = True
        print(
            "\ninterrupted: finishing this update, then saving a checkpoint (Ctrl-C again to quit at once)",
            file=sys.stderr,
            flush=True,
        )
        self.restore()

    def restore(self) -> None:
        if self._installed:
            signal.signal(signal.SIGINT, self._previous)
            self._installed = False
