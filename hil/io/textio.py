"""Every input file opened and read within bounds: by what is read, never by what ``stat``
says, and from regular files only unless the caller takes a stream.

A hostile or broken input (``/dev/zero``, a FIFO no one writes, one endless line, a binary
file named .csv) would otherwise be read into memory whole, or block forever. Text is read
as bytes a line at a time and each line decoded on its own, so a bad byte is reported at
its own line, and every line before it is still delivered.
"""

from __future__ import annotations

import io
import os
import stat
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, BinaryIO

from hil.errors import HilError
from hil.io.waiting import StoppableStream

MAX_LINE_BYTES = 4096  # far beyond any row we read: a truth row is ~400 bytes, candump's ~170
BOM = "\ufeff"  # what spreadsheets put before a UTF-8 file's first line


def _kind(mode: int) -> str:
    """What a file that is not a regular one is, in words."""
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def _refusal(
    path: str | Path, mode: int, what: str, stream: bool, stream_flag: str | None
) -> HilError | None:
    """Why a file of this ``st_mode`` is not read as a ``what``, or None when it is."""
    if stat.S_ISDIR(mode):
        return HilError(f"{path}: a folder, not a {what}")
    if stat.S_ISREG(mode) or stream:
        return None
    how = f"{stream_flag} reads one from a stream" if stream_flag else f"a {what} is read from a file"
    return HilError(f"{path}: {_kind(mode)}, not a regular file ({how})")


def check_input(path: str | Path, what: str, *, stream: bool = False, stream_flag: str | None = None) -> None:
    """What :func:`open_input` would refuse, said before anything is opened (a FIFO opened
    and closed again would let its writer go on into a pipe no one reads)."""
    try:
        mode = os.stat(path).st_mode
    except OSError as exc:
        raise HilError(f"{path}: cannot read the {what} ({exc.strerror})") from None
    except ValueError:  # a NUL in the name
        raise HilError(f"{str(path)!r}: cannot read the {what} (a NUL character in its name)") from None
    refusal = _refusal(path, mode, what, stream, stream_flag)
    if refusal is not None:
        raise refusal


def open_input(
    path: str | Path,
    what: str,
    *,
    stream: bool = False,
    stream_flag: str | None = None,
    should_stop: Callable[[], bool] = lambda: False,
) -> BinaryIO:
    """``path`` opened for reading, binary and buffered, or one line naming it: missing, a
    folder, or (unless ``stream``) not a regular file; ``stream_flag`` names what would read
    one. Never blocks in ``open``: the file is opened non-blocking (a FIFO with no writer
    would block there, deaf to signals) and looked at before anything is read. A stream
    asked for is read in waits that ``should_stop()`` ends (hil.io.waiting.StoppableStream):
    its writer is waited for as any reader does, until a stop."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC | os.O_NONBLOCK)
    except OSError as exc:
        raise HilError(f"{path}: cannot read the {what} ({exc.strerror})") from None
    except ValueError:  # a NUL in the name
        raise HilError(f"{str(path)!r}: cannot read the {what} (a NUL character in its name)") from None
    try:
        mode = os.fstat(fd).st_mode
        refusal = _refusal(path, mode, what, stream, stream_flag)
        if refusal is not None:
            raise refusal
        if stat.S_ISREG(mode):
            os.set_blocking(fd, True)
            return os.fdopen(fd, "rb")
        return io.BufferedReader(StoppableStream(fd, should_stop))  # type: ignore[return-value]
    except BaseException:
        os.close(fd)
        raise


def read_bounded(path: str | Path, what: str, max_bytes: int) -> bytes:
    """A whole small file (a regular one), refused unread beyond its ``max_bytes``th byte."""
    with open_input(path, what) as f:
        try:
            data = f.read(max_bytes + 1)
        except OSError as exc:
            raise HilError(f"{path}: cannot read the {what} ({exc.strerror})") from None
    if len(data) > max_bytes:
        raise HilError(f"{path}: more than {max_bytes} bytes: larger than a {what} can be")
    return data


def decode_utf8(data: bytes, path: str | Path) -> str:
    """A file's bytes as text, or one line naming the line and column of the first bad byte."""
    try:
        return data.decode("utf-8").removeprefix(BOM)
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        column = exc.start - (data.rfind(b"\n", 0, exc.start) + 1) + 1
        raise HilError(f"{path}, line {line}: {_not_utf8(data[exc.start], column)}") from None


def _not_utf8(byte: int, column: int) -> str:
    return f"not UTF-8 text (byte 0x{byte:02x} at column {column})"


class LineError(ValueError):
    """A line that cannot be text: too long, or not UTF-8. ``line`` is its number."""

    def __init__(self, line: int, problem: str) -> None:
        super().__init__(problem)
        self.line = line
        self.problem = problem


class TextLines:
    """The lines of a binary file as text (newline kept, ``\\r\\n`` as ``\\n``), each read
    within MAX_LINE_BYTES and decoded on its own: a longer line or a bad byte is a
    :class:`LineError` at its own line, every line before it delivered. ``line`` is the
    number of the last line given. Stands for a text file where python-can's readers take
    one (they iterate it); ``close()`` and the rest are the binary file's.

    For a capture: ``check`` says what is wrong with a line (None: nothing), a LineError at
    that line; ``whole_lines``: a last line without its newline is one too (the file was cut
    inside it, and what is left of it may still parse, as a shorter frame)."""

    def __init__(
        self,
        file: IO[bytes],
        *,
        check: Callable[[str], str | None] | None = None,
        whole_lines: bool = False,
    ) -> None:
        self._file = file
        self.line = 0
        self._peeked: str | None = None
        self._check = check
        self._whole_lines = whole_lines

    def __iter__(self) -> TextLines:
        return self

    def peek(self) -> str:
        """The next line, which the next ``next()`` gives again ('' at the end)."""
        if self._peeked is None:
            self._peeked = next(self, "")
        return self._peeked

    def __next__(self) -> str:
        if self._peeked is not None:
            line, self._peeked = self._peeked, None
            if not line:
                raise StopIteration
            return line
        raw = self._file.readline(MAX_LINE_BYTES + 1)
        if not raw:
            raise StopIteration
        self.line += 1
        if len(raw) > MAX_LINE_BYTES and not raw.endswith(b"\n"):
            raise LineError(self.line, f"longer than {MAX_LINE_BYTES} bytes")
        if self._whole_lines and not raw.endswith(b"\n"):
            raise LineError(self.line, "cut: the file ends inside this line")
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise LineError(self.line, _not_utf8(raw[exc.start], exc.start + 1)) from None
        if self.line == 1:
            text = text.removeprefix(BOM)
        text = text[:-2] + "\n" if text.endswith("\r\n") else text
        problem = self._check(text) if self._check is not None else None
        if problem is not None:
            raise LineError(self.line, problem)
        return text

    def __getattr__(self, name: str) -> object:  # close(), closed, … of the file itself
        return getattr(self._file, name)


def bounded_lines(f: IO[bytes], path: str | Path) -> Iterator[str]:
    """The lines of binary file ``f`` as :class:`TextLines` gives them; a line that cannot
    be text is one error naming the file and the line."""
    lines = TextLines(f)
    while True:
        try:
            line = next(lines)
        except StopIteration:
            return
        except LineError as exc:
            raise HilError(f"{path}, line {exc.line}: {exc.problem}") from None
        except OSError as exc:
            raise HilError(f"{path}, line {lines.line + 1}: cannot read ({exc.strerror})") from None
        yield line
