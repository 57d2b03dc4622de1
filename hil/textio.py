"""Text input read within bounded memory: line by line, no line longer than a limit.

A hostile or broken file (one endless line, a binary file named .csv) would otherwise be
read into memory whole by ``readline`` or ``read_text``.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import TextIO

from hil.errors import HilError

MAX_LINE_CHARS = 4096  # far beyond any row we read: a truth row is ~400 characters


def bounded_lines(f: TextIO, path: str | Path, *, first_line: int = 1) -> Iterator[str]:
    """The lines of ``f``, each as read (with its newline); a line longer than
    MAX_LINE_CHARS is an error naming the file and the line, raised before it is read whole."""
    for number in range(first_line, 1 << 62):
        line = f.readline(MAX_LINE_CHARS + 1)
        if not line:
            return
        if len(line) > MAX_LINE_CHARS:
            raise HilError(f"{path}, line {number}: longer than {MAX_LINE_CHARS} characters")
        yield line
