"""Ctrl-C that lands between optimiser steps, never inside the data loader's machinery.

A ``KeyboardInterrupt`` raised at an arbitrary point can land while the loader is spawning
its worker processes, and the half-built iterator then hangs on shutdown. While a
:class:`StepBoundaryInterrupt` is active, the first SIGINT only sets a flag that the loop
reads after each step; a second SIGINT raises at once, as usual.
"""

from __future__ import annotations

import signal
import threading
from types import FrameType


class StepBoundaryInterrupt:
    def __init__(self) -> None:
        self.requested = threading.Event()
        self._previous = None

    def _on_sigint(self, signum: int, frame: FrameType | None) -> None:
        self.requested.set()
        signal.signal(signal.SIGINT, signal.default_int_handler)

    def check(self) -> None:
        """Raises ``KeyboardInterrupt`` if a Ctrl-C came since the last check."""
        if self.requested.is_set():
            raise KeyboardInterrupt

    def __enter__(self) -> StepBoundaryInterrupt:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._on_sigint)
        return self

    def __exit__(self, *exc) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None
