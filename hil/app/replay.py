"""Replay: the estimator's code path over a python-can capture, as fast as possible or paced."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import can

from estimator.node import EstimatorNode
from hil.io.capture import paced, read_blocks, read_capture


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
    if not realtime and speed is None and to_bus is None:
        for block in read_blocks(capture):
            if should_stop():
                break
            node.on_block(block)
            n += len(block)
            if on_progress is not None:
                on_progress(n)
        return n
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
