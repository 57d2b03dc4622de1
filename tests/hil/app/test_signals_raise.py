"""SIGINT and SIGTERM raised where the main thread waits (hil tune's wait on its workers), and
held back while a line of its log is written, so that a line and its count are never cut."""

from __future__ import annotations

import os
import signal
import time

import pytest

from hil.app.shutdown import Interrupted, SignalsRaise


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_is_raised_where_the_main_thread_is_and_the_handlers_are_put_back(sig):
    before = signal.getsignal(sig)
    with pytest.raises(Interrupted) as stop, SignalsRaise():
        os.kill(os.getpid(), sig)
        time.sleep(5)  # a wait (as on the workers): broken off by the handler's raise
    assert stop.value.signal_name == sig.name and isinstance(stop.value, KeyboardInterrupt)
    assert signal.getsignal(sig) is before


def test_a_signal_inside_a_deferred_block_is_raised_when_the_block_ends():
    done = []
    with pytest.raises(Interrupted) as stop, SignalsRaise() as signals:
        with signals.deferred():
            os.kill(os.getpid(), signal.SIGTERM)
            done.append("the line")
            done.append("its count")
        done.append("never")
    assert done == ["the line", "its count"] and stop.value.signal_name == "SIGTERM"


def test_a_block_that_raises_keeps_its_own_error():
    with pytest.raises(OSError, match="disk full"), SignalsRaise() as signals, signals.deferred():
        os.kill(os.getpid(), signal.SIGINT)
        raise OSError("disk full")
