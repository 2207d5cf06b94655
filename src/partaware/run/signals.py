"""The stop request: SIGTERM or SIGINT asks a training loop to stop at the end of its current update
(it checkpoints, so the run is resumable); a second signal stops at once."""

from __future__ import annotations

import signal
from typing import Any


class StopRequest:
    """A context manager that turns SIGTERM and SIGINT into a flag, :attr:`signal`, the loop reads."""

    def __init__(self) -> None:
        #: the signal that asked to stop, or None
        self.signal: int | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> StopRequest:
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                self._previous[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread: leave signals alone
                pass
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signal is not None:  # a second signal: stop now
            raise KeyboardInterrupt
        self.signal = signum

    def __exit__(self, *exc: Any) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
