"""The damage python-can's text readers pass over, named at its line: they are given the
capture's lines (hil.io.textio.TextLines) and read them as they always do, and what they
would skip or read short is a :class:`~hil.io.textio.LineError` instead.

``.log`` and ``.csv`` readers raise on a line they cannot parse; the ``.asc`` reader skips
any line that is not a frame (events it does not read look the same as junk to it), and the
``.trc`` reader skips one of an unknown type and logs one it cannot split. A frame whose
data is shorter than its DLC (its hex cut: ``0A0#A2007`` is 2 bytes and a nibble) is read
by all four as a shorter frame. Here a line is damage when it cannot be a line of its
format at all (:data:`LINE_CHECKS`), when python-can's reader says it could not parse it,
or when the frame read from it has fewer or more bytes than its DLC says.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import can
from can.io.asc import ASC_MESSAGE_REGEX, ASC_TRIGGER_REGEX

from hil.io.textio import LineError, TextLines

# The lines of an .asc file python-can's ASCReader reads past, that a logger writes: its
# header (date, base, internal events, comments), the trigger block's start and end, and
# every timestamped line (a frame, or an event it does not read: statistics, chip status).
_ASC_OTHER = re.compile(
    r"(//|date\s|base\s|(no\s+)?internal\s+events\s+logged|end\s+triggerblock|\d+\.\d+(\s|$))",
    re.IGNORECASE,
)
# Every line of a .trc file but its ';' header and comments starts with the message number
# (v1.x: "12)").
_TRC_LINE = re.compile(r"\d+\)?(\s|$)")


def asc_line_problem(line: str) -> str | None:
    """What a line cannot be in an ASC capture, or None if it may be one of its lines."""
    text = line.strip()
    if not text or ASC_MESSAGE_REGEX.match(text) or ASC_TRIGGER_REGEX.match(text) or _ASC_OTHER.match(text):
        return None
    return f"not a line of an ASC capture: {text[:40]!r}"


def trc_line_problem(line: str) -> str | None:
    """What a line cannot be in a PCAN TRC capture, or None if it may be one of its lines."""
    text = line.strip()
    if not text or text.startswith(";") or _TRC_LINE.match(text):
        return None
    return f"not a line of a TRC capture (no message number): {text[:40]!r}"


LINE_CHECKS: dict[str, Callable[[str], str | None]] = {".asc": asc_line_problem, ".trc": trc_line_problem}


def frame_problem(msg: can.Message) -> str | None:
    """A data frame whose bytes are not as many as its DLC says (a classic frame's DLC 9–15
    carries 8), or None."""
    if msg.is_remote_frame or msg.is_error_frame:
        return None
    expected = msg.dlc if msg.is_fd else min(msg.dlc, 8)
    if len(msg.data) == expected:
        return None
    return f"a frame of DLC {msg.dlc} with {len(msg.data)} data bytes: its data cut or damaged"


class _ParseFailures(logging.Filter):
    """python-can's reader logging a line it could not parse (and going on): the first such
    line noted, the record not printed (it is said as the capture's error instead)."""

    def __init__(self, lines: TextLines) -> None:
        super().__init__()
        self.lines = lines
        self.line: int | None = None

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno < logging.WARNING:
            return True
        if self.line is None:
            self.line = self.lines.line
        return False


READER_LOGGERS = ("can.io.trc",)  # python-can's text readers that log a line they skip


@contextmanager
def checked(reader: can.io.generic.MessageReader, lines: TextLines) -> Iterator[Iterator[can.Message]]:
    """The frames of python-can's text ``reader`` over ``lines``, a LineError at the first
    frame read short or line its reader logged as unparsable."""
    failures = _ParseFailures(lines)
    loggers = [logging.getLogger(name) for name in READER_LOGGERS]
    for log in loggers:
        log.addFilter(failures)
    try:
        yield _frames(reader, lines, failures)
    finally:
        for log in loggers:
            log.removeFilter(failures)


def _frames(
    reader: can.io.generic.MessageReader, lines: TextLines, failures: _ParseFailures
) -> Iterator[can.Message]:
    for msg in reader:
        _raise_failure(failures)
        problem = frame_problem(msg)
        if problem is not None:
            raise LineError(lines.line, problem)
        yield msg
    _raise_failure(failures)


def _raise_failure(failures: _ParseFailures) -> None:
    if failures.line is not None:
        raise LineError(failures.line, "python-can's reader cannot parse this line")
