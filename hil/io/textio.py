"""Text input read within bounded memory: line by line, no line longer than a limit.

A hostile or broken file (one endless line, a binary file named .csv) would otherwise be
read into memory whole by ``readline`` or ``read_text``.
"""

from __future__ import annotations

from collections.abc import Iterator
from itertools import count
from pathlib import Path
from typing import IO

from hil.errors import HilError

MAX_LINE_CHARS = 4096  # far beyond any row we read: a truth row is ~400 characters


def read_line(f: IO[str]) -> str:
    """The next line of ``f`` with its newline ('' at the end); a line longer than
    MAX_LINE_CHARS is a ValueError, raised before it is read whole."""
    line = f.readline(MAX_LINE_CHARS + 1)
    if len(line) > MAX_LINE_CHARS:
        raise ValueError(f"a line longer than {MAX_LINE_CHARS} characters")
    return line


def bounded_lines(f: IO[str], path: str | Path) -> Iterator[str]:
    """The lines of ``f``, each as read (with its newline); a line longer than
    MAX_LINE_CHARS is an error naming the file and the line."""
    for number in count(1):
        try:
            line = read_line(f)
        except ValueError:
            raise HilError(f"{path}, line {number}: longer than {MAX_LINE_CHARS} characters") from None
        if not line:
            return
        yield line
