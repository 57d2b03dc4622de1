"""Waits that a signal ends: slept in short slices, the stop flag checked between them.

A signal handler that only sets a flag (hil.app.shutdown) does not end a sleep: Python
resumes it for what is left (PEP 475), so one long sleep would outlast a SIGTERM.
"""

from __future__ import annotations

import time
from collections.abc import Callable

SLICE_S = 0.05  # a stop is seen within this; pacing keeps its absolute deadlines meanwhile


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
