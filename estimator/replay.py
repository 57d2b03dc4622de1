"""Replay: the estimator's code path over a python-can capture (.log, .blf, .asc, ...).

Captures are streamed through python-can's readers, never loaded whole. By default
as fast as possible; ``realtime`` keeps the original timing (python-can's
MessageSync), ``speed`` plays at a factor of it against absolute deadlines, and
``to_bus`` also puts every frame, and the estimates, onto a bus.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can

from estimator.node import EstimatorNode
from hil.errors import HilError


def read_capture(path: str | Path) -> Iterator[can.Message]:
    """The frames of a capture, in order; a file python-can cannot read is one clear error."""
    path = Path(path)
    if not path.is_file():
        raise HilError(f"{path}: no such capture file")
    try:
        reader = can.LogReader(str(path))
    except Exception as exc:  # python-can's readers raise what their format's parser raises
        raise HilError(f"{path}: cannot open capture ({exc})") from None
    count = 0
    with reader:
        try:
            for msg in reader:
                count += 1
                yield msg
        except HilError:
            raise
        except Exception as exc:  # struct.error, ValueError, zlib.error, … from the format's parser
            raise HilError(f"{path}: unreadable after frame {count} ({type(exc).__name__}: {exc})") from None


def paced(messages: Iterator[can.Message], *, realtime: bool, speed: float | None) -> Iterator[can.Message]:
    """The frames at their original timing (``realtime``) or at ``speed`` times it."""
    if realtime:
        yield from can.MessageSync(messages, timestamps=True)
        return
    if speed is None:
        yield from messages
        return
    first: float | None = None
    wall0 = time.monotonic()
    for msg in messages:
        if first is None:
            first = msg.timestamp
        delay = wall0 + (msg.timestamp - first) / speed - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        yield msg


def replay_into(
    node: EstimatorNode,
    capture: str | Path,
    *,
    realtime: bool = False,
    speed: float | None = None,
    to_bus: can.BusABC | None = None,
    should_stop: Callable[[], bool] = lambda: False,
    on_progress: Callable[[int], None] | None = None,
) -> int:
    """Feed a capture to ``node`` (and onto ``to_bus``); returns the number of frames read."""
    n = 0
    for msg in paced(read_capture(capture), realtime=realtime, speed=speed):
        if should_stop():
            break
        if to_bus is not None:
            try:
                to_bus.send(msg)
            except can.CanError:
                node.publish_errors += 1
        node.on_message_received(msg)
        n += 1
        if on_progress is not None and n % 10000 == 0:
            on_progress(n)
    return n
