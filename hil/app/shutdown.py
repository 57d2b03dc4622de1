"""Ctrl-C and SIGTERM as a flag that loops poll, so files are closed between frames.

Raising from a signal handler could land in the middle of a writer's flush; a
flag lets the loop stop at a frame boundary and the ``with`` blocks around it close
every file. A second Ctrl-C raises KeyboardInterrupt for the impatient.
"""

from __future__ import annotations

import signal
import threading
from types import FrameType, TracebackType


class StopRequested:
    """Context manager that turns SIGINT and SIGTERM into ``self.requested = True``."""

    def __init__(self) -> None:
        self.requested = False
        self.signal_name: str | None = None
        self._previous: dict[int, object] = {}

    def __call__(self) -> bool:
        return self.requested

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.requested = True
        self.signal_name = signal.Signals(signum).name

    def __enter__(self) -> StopRequested:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)  # type: ignore[arg-type]
