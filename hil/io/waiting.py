"""Waits that a signal ends: slept in short slices, the stop flag checked between them.

A signal handler that only sets a flag (hil.app.shutdown) does not end a sleep: Python
resumes it for what is left (PEP 475), so one long sleep would outlast a SIGTERM; nor a
blocking read of a FIFO or device, read here in polls of the same slices.
"""

from __future__ import annotations

import contextlib
import io
import os
import select
import socket
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

SLICE_S = 0.05  # a stop is seen within this; pacing keeps its absolute deadlines meanwhile

# Inside breaking_off(): how deep. hil.app.shutdown's stop handler raises there instead of
# only setting its flag, since the call in it cannot be sliced.
_breaking_off = 0


@contextlib.contextmanager
def breaking_off() -> Iterator[None]:
    """A call that blocks in a way no flag reaches (a bus driver's connect or handshake) is
    broken off by a signal: the stop handler raises hil.app.shutdown.Interrupted in it."""
    global _breaking_off
    _breaking_off += 1
    try:
        yield
    finally:
        _breaking_off -= 1


def is_breaking_off() -> bool:
    return _breaking_off > 0


def wait_until(
    deadline_s: float, should_stop: Callable[[], bool], nap: Callable[[float], None] = time.sleep
) -> bool:
    """Wait until ``time.monotonic()`` reaches ``deadline_s`` or ``should_stop()`` is true, in
    naps of at most SLICE_S (``nap``: time.sleep, or a recorder's wait that writes frames
    meanwhile). True if stopped. A deadline that is not a number ends the wait at once."""
    while not should_stop():
        left_s = deadline_s - time.monotonic()
        if not left_s > 0:
            return False
        nap(min(left_s, SLICE_S))
    return True


def resolved(
    host: str, port: int, deadline: float, should_stop: Callable[[], bool] = lambda: False
) -> list[Any] | None:
    """``host``'s TCP addresses (socket.getaddrinfo), resolved in a thread of its own and waited
    for in slices: a resolver that does not answer cannot be broken off by a signal, a wait for
    its thread can. None at a stop, TimeoutError at ``deadline``, the resolver's OSError."""
    found: list[Any] = []

    def resolve() -> None:
        try:
            found.append(socket.getaddrinfo(host, port, type=socket.SOCK_STREAM))
        except OSError as exc:
            found.append(exc)

    resolver = threading.Thread(target=resolve, name=f"resolve {host}", daemon=True)
    resolver.start()
    while not found:
        if should_stop():
            return None
        left_s = deadline - time.monotonic()
        if left_s <= 0:
            raise TimeoutError
        resolver.join(min(left_s, SLICE_S))
    if isinstance(found[0], OSError):
        raise found[0]
    return found[0]  # type: ignore[no-any-return]


class StoppableStream(io.RawIOBase):
    """A FIFO or device's file descriptor (non-blocking), read in waits of SLICE_S with
    ``should_stop`` checked between: a stop ends the stream as its end would, whether no
    writer has come yet or one is silent (a blocking read would outlast any SIGTERM). On
    Linux a FIFO no writer has opened yet polls as not ready, not as hung up."""

    def __init__(self, fd: int, should_stop: Callable[[], bool]) -> None:
        super().__init__()
        self._fd = fd
        self._should_stop = should_stop
        self._poll = select.poll()
        self._poll.register(fd, select.POLLIN | select.POLLPRI)

    def readable(self) -> bool:
        return True

    def fileno(self) -> int:
        return self._fd

    def readinto(self, buffer: Any) -> int:
        while not self._should_stop():
            if not self._poll.poll(SLICE_S * 1000):
                continue
            try:
                return os.readv(self._fd, [buffer])  # data, or 0 once every writer has gone
            except BlockingIOError:  # another reader took it first
                continue
        return 0

    def close(self) -> None:
        if not self.closed:
            try:
                os.close(self._fd)
            finally:
                super().close()
