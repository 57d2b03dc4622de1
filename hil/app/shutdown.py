"""Ctrl-C and SIGTERM as a flag that loops poll, so files are closed between frames.

Raising from a signal handler could land in the middle of a writer's flush; a
flag lets the loop stop at a frame boundary and the ``with`` blocks around it close
every file. A second Ctrl-C raises KeyboardInterrupt for the impatient.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from types import FrameType, TracebackType
from typing import TypeVar

from hil.io.waiting import is_breaking_off


class _Handling:
    """SIGINT and SIGTERM handled by ``self._handle`` inside ``with`` (in the main thread only:
    Python takes signals there), the previous handlers back on exit."""

    _previous: dict[int, object]

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        raise NotImplementedError

    def __enter__(self: _H) -> _H:
        self._previous = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)  # type: ignore[arg-type]


_H = TypeVar("_H", bound=_Handling)


class StopRequested(_Handling):
    """Context manager that turns SIGINT and SIGTERM into ``self.requested = True``."""

    def __init__(self) -> None:
        self.requested = False
        self.signal_name: str | None = None

    def __call__(self) -> bool:
        return self.requested

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.requested = True
        self.signal_name = signal.Signals(signum).name
        if is_breaking_off():  # a call no flag reaches (hil.io.waiting.breaking_off): end it now
            raise Interrupted(self.signal_name)


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM, raised where the main thread is (:class:`SignalsRaise`); a
    KeyboardInterrupt, so that what undoes a Ctrl-C undoes it too. ``signal_name``: which."""

    def __init__(self, signal_name: str) -> None:
        super().__init__(signal_name)
        self.signal_name = signal_name


class SignalsRaise(_Handling):
    """Context manager that turns SIGINT and SIGTERM into :class:`Interrupted`, for a caller
    that waits on others (worker processes, a cluster) rather than looping over frames: the
    wait is broken off at once, and the caller's ``with`` and ``except`` blocks do the rest.
    What must not be cut (a line of a log, and its count) goes in :meth:`deferred`."""

    def __init__(self) -> None:
        self._deferring = 0
        self._pending: str | None = None

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        name = signal.Signals(signum).name
        if self._deferring:
            self._pending = self._pending or name
            return
        raise Interrupted(name)

    @contextlib.contextmanager
    def deferred(self) -> Iterator[None]:
        """A signal that comes inside is raised when the block ends (unless it raised itself)."""
        self._deferring += 1
        try:
            yield
        finally:
            self._deferring -= 1
        if self._pending and not self._deferring:
            name, self._pending = self._pending, None
            raise Interrupted(name)
