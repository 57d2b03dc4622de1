"""Output folders and files: never clobbered, never written through a link, never an input.

The one output policy of every command (docs/cli.md, files a run writes):

- Every path a command writes is checked against every path it reads (by any name: ``./x``,
  a symbolic or a hard link) and against the others it writes, before anything is opened
  (:func:`refuse_aliases`); so is a symbolic link or anything but a regular file where an
  output goes (:func:`check_output_path`). Inputs are checked before any output is made: a
  refused run makes no folder and no file.
- A folder named with ``-o`` is used if it is new or empty; one holding anything is refused
  unless ``force``, and then only the names the command writes are removed first, the rest
  left as found. A file named by an option (``--record``, ``convert -o``) is treated alike: an
  existing one is refused unless ``force`` (:func:`check_new_file`). A default folder is never
  replaced: it gets a fresh name (``runs/demo-<date>-<time>``, replay's ``CAPTURE.replay``, then
  ``-2``, ``-3``, …).
- Every output file is written under a temporary name beside it and renamed over the target
  when complete (:func:`open_output`, :class:`StagedName`): a failed run leaves the file that
  was there as it was (with none there, what it wrote keeps the name: nothing recorded is lost
  to a crash), and a hard link's other names keep their content. Only what is streamed
  live (a live recording, the live service's estimates, the tuner's evaluation log) is written
  in place, so that a SIGKILL loses at most its last second.
- Files are made 0644 and folders 0755 (the umask may narrow them, never widen them: the
  command line adds 022 to it, hil.cli.main).
"""

from __future__ import annotations

import contextlib
import fnmatch
import io
import itertools
import os
import shutil
import stat
from collections.abc import Iterable
from pathlib import Path
from typing import IO, Any

from hil.errors import HilError, write_error

FILE_MODE = 0o644
FOLDER_MODE = 0o755


def ensure_folder(path: str | Path) -> Path:
    """A folder that exists (made if need be), or one clear error: for the folders a command
    makes inside an output folder it has already chosen."""
    p = Path(path)
    try:
        p.mkdir(FOLDER_MODE, parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise HilError(f"{p}: exists and is not a folder") from None
    except OSError as exc:
        raise HilError(f"{p}: cannot create folder ({exc.strerror})") from None
    return p


def check_output_path(path: str | Path) -> bool:
    """Whether a file is at ``path`` already; one line if a symbolic link or anything but a
    regular file is: an output is never written through it."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return False
    if stat.S_ISLNK(st.st_mode):
        raise HilError(f"{path}: a symbolic link; outputs are never written through one (remove it)")
    if not stat.S_ISREG(st.st_mode):
        raise HilError(f"{path}: exists and is not a regular file; outputs are written to files only")
    return True


def _remove_old_file(p: Path) -> None:
    """Make room for a new file at ``p``: an old regular file is unlinked (not truncated: a
    hard link to it elsewhere keeps its content)."""
    if check_output_path(p):
        os.unlink(p)


def _new_file(p: Path) -> int:
    """A file descriptor of a file made anew at ``p`` (which must not exist)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC
    try:
        return os.open(p, flags, FILE_MODE)
    except FileExistsError:  # made by someone else meanwhile
        raise HilError(f"{p}: appeared while it was being written; left as it is") from None


def staging_path(target: Path) -> Path:
    """The temporary name beside ``target`` it is written under: hidden, unique to the process,
    ending in the target's own name (python-can picks a format by the name's suffixes)."""
    return target.with_name(f".hil-{os.getpid()}-{target.name}")


class StagedName:
    """An output written by name by a library (python-can's writers, rerun): made empty at
    :attr:`temp`, renamed over the target by :meth:`commit`, removed by :meth:`discard`."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.replaces = check_output_path(self.path)  # a file is there that a failed run must keep
        self.temp = staging_path(self.path)
        _remove_old_file(self.temp)  # a leftover of a SIGKILLed run with this pid
        os.close(_new_file(self.temp))
        self.done = False

    def commit(self) -> None:
        """The file complete: it takes the target's name (an old file there is replaced whole)."""
        if not self.done:
            self.done = True
            check_output_path(self.path)  # a link put there meanwhile is not written through
            try:
                os.replace(self.temp, self.path)
            except OSError as exc:
                raise write_error(self.path, exc) from None

    def discard(self) -> None:
        """The target stays as it was; what was written goes."""
        if not self.done:
            self.done = True
            with contextlib.suppress(OSError):
                os.unlink(self.temp)

    def abandon(self) -> None:
        """The run failed: a file that was at the target stays as it was; with none there, what
        was written takes the name (nothing recorded is lost to a crash)."""
        if self.replaces:
            self.discard()
        else:
            with contextlib.suppress(HilError):
                self.commit()


class _Staged:
    """A file object written at a temporary name: :meth:`close` renames it over the target;
    :meth:`abandon` (leaving a ``with`` block by an exception, or being garbage-collected
    unclosed) keeps a file that was at the target, as :meth:`StagedName.abandon` says."""

    _staged: StagedName

    def write(self, data: Any) -> int:
        try:
            return super().write(data)  # type: ignore[misc]
        except OSError as exc:  # a write's OSError names no file: this one does
            raise write_error(self._staged.path, exc) from None

    def flush(self) -> None:
        try:
            super().flush()  # type: ignore[misc]
        except OSError as exc:
            raise write_error(self._staged.path, exc) from None

    def close(self) -> None:
        if self.closed:  # type: ignore[attr-defined]
            return
        try:
            super().close()  # type: ignore[misc]
        except (OSError, HilError) as exc:  # the last flush failed: what was there stays
            self._staged.discard()
            if isinstance(exc, HilError):
                raise
            raise write_error(self._staged.path, exc) from None
        self._staged.commit()

    def abandon(self) -> None:
        with contextlib.suppress(OSError, ValueError, HilError):
            super().close()  # type: ignore[misc]
        self._staged.abandon()

    def __exit__(self, exc_type: type[BaseException] | None, *rest: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abandon()

    def __del__(self) -> None:
        if not self.closed:  # type: ignore[attr-defined]
            self.abandon()


class _StagedText(_Staged, io.TextIOWrapper):
    pass


class _StagedBinary(_Staged, io.BufferedWriter):
    pass


def open_output(path: str | Path, mode: str = "w", *, in_place: bool = False, **kwargs: Any) -> IO[Any]:
    """A new file at ``path`` open for writing (``mode`` "w" or "wb", ``kwargs`` as open's
    ``encoding``, ``newline``), made as the module says: written under a temporary name and
    renamed over ``path`` when closed, or with ``in_place`` (a stream a SIGKILL must not lose)
    made at ``path`` at once. An OSError of a write is raised as is."""
    p = Path(path)
    if in_place:
        _remove_old_file(p)
        return os.fdopen(_new_file(p), mode, **kwargs)
    staged = StagedName(p)
    raw = io.FileIO(os.open(staged.temp, os.O_WRONLY | os.O_NOFOLLOW | os.O_CLOEXEC), "w")
    if "b" in mode:
        binary = _StagedBinary(raw)
        binary._staged = staged
        return binary
    text = _StagedText(io.BufferedWriter(raw), **kwargs)
    text._staged = staged
    return text


def write_output(path: str | Path, text: str) -> None:
    """``text`` (UTF-8) as a new file at ``path`` (:func:`open_output`); a write error is one
    line naming the file."""
    try:
        with open_output(path, "w", encoding="utf-8") as f:
            f.write(text)
    except OSError as exc:
        raise write_error(path, exc) from None


def claim_output(path: str | Path) -> Path:
    """An empty new file at ``path`` (made in place) for a library that writes it by its name
    and streams into it (a live recording): it then finds a regular file of ours there."""
    open_output(path, "wb", in_place=True).close()
    return Path(path)


def check_new_file(path: str | Path, force: bool, option: str) -> Path:
    """A file named by ``option`` (``--record``, ``-o``): one that exists is refused, as ``-o``
    refuses a folder that is not empty, unless ``force``."""
    p = Path(path)
    if check_output_path(p) and not force:
        raise HilError(f"{p}: exists; choose another {option}, or give --force to replace it")
    if not p.parent.is_dir():
        raise HilError(f"{p}: no folder {p.parent} to write it in")
    return p


def _identity(path: Path) -> tuple[object, ...]:
    """What makes two names one file: its device and inode if it exists, else its real path."""
    try:
        st = os.stat(path)
    except OSError:
        return ("path", os.path.realpath(path))
    return ("inode", st.st_dev, st.st_ino)


def refuse_aliases(outputs: Iterable[str | Path | None], inputs: Iterable[str | Path | None]) -> None:
    """One line if an output is one of the inputs (by any name) or two outputs are one file:
    checked before anything is opened, so a refused run writes nothing."""
    outs = [Path(o) for o in outputs if o is not None]
    refuse_overwriting_inputs(outs, inputs)
    seen: dict[tuple[object, ...], Path] = {}
    for out in outs:
        key = _identity(out)
        if key in seen:
            raise HilError(f"{out}: is also {seen[key]}, another output of this run; choose another name")
        seen[key] = out


def refuse_overwriting_inputs(outputs: Iterable[str | Path], inputs: Iterable[str | Path | None]) -> None:
    """One line if an output is one of the inputs, by any name (``./x``, a link, a hard
    link): it would be destroyed before, or while, it is read."""
    ins = [Path(i) for i in inputs if i is not None]
    for out in map(Path, outputs):
        for i in ins:
            try:
                same = os.path.samefile(out, i)
            except OSError:  # one of them does not exist (yet): not the same file
                continue
            if same:
                raise HilError(f"{out}: is the input {i}; choose another output, it would be overwritten")


def _ours(name: str, writes: Iterable[str]) -> bool:
    return any(fnmatch.fnmatchcase(name, pattern) for pattern in writes)


def _remove_ours(folder: Path, writes: tuple[str, ...]) -> None:
    """The entries of ``folder`` a command writes (``writes``: names or fnmatch patterns),
    removed: files and links unlinked (a link's target untouched), folders removed whole."""
    for name in os.listdir(folder):
        if not _ours(name, writes):
            continue
        path = folder / name
        if stat.S_ISDIR(os.lstat(path).st_mode):
            shutil.rmtree(path)
        else:
            os.unlink(path)


def _refuse_inputs_among(folder: Path, writes: tuple[str, ...], inputs: Iterable[str | Path | None]) -> None:
    """One line if an input is one of the names a command writes in ``folder``."""
    if folder.is_dir():
        ours = [folder / name for name in os.listdir(folder) if _ours(name, writes)]
        refuse_overwriting_inputs(ours, inputs)


def _make_folder(p: Path) -> Path:
    try:
        p.parent.mkdir(FOLDER_MODE, parents=True, exist_ok=True)
        p.mkdir(FOLDER_MODE)
    except FileExistsError:
        raise
    except OSError as exc:
        raise HilError(f"{p}: cannot create folder ({exc.strerror})") from None
    return p


def chosen_folder(
    path: str | Path,
    writes: tuple[str, ...],
    *,
    force: bool = False,
    inputs: Iterable[str | Path | None] = (),
) -> Path:
    """The output folder given with ``-o``: made if new; an existing one must be a folder and
    empty, unless ``force``: then the names of ``writes`` in it are removed first (but never
    an input of the run), the rest left as found."""
    p = Path(path)
    if not p.exists():
        try:
            return _make_folder(p)
        except FileExistsError:
            pass  # made meanwhile: checked as an existing one
    if not p.is_dir():
        raise HilError(f"{p}: exists and is not a folder")
    if not os.listdir(p):
        return p
    if not force:
        raise HilError(
            f"{p}: exists and is not empty; choose another -o, or give --force to write into it "
            "(the files this command writes are replaced, the rest left)"
        )
    _refuse_inputs_among(p, writes, inputs)
    try:
        _remove_ours(p, writes)
    except OSError as exc:
        raise HilError(f"{p}: cannot replace the files of an earlier run ({exc.strerror})") from None
    return p


def fresh_folder(base: str | Path) -> Path:
    """A new folder for a default run folder: ``base``, or ``base-2``, ``base-3``, … if taken
    (two runs started in the same second never share one)."""
    base = Path(base)
    for n in itertools.count(1):
        p = base if n == 1 else base.with_name(f"{base.name}-{n}")
        try:
            return _make_folder(p)
        except FileExistsError:
            continue
    raise AssertionError("unreachable")


def output_folder(
    chosen: str | Path | None,
    default: str | Path,
    writes: tuple[str, ...],
    *,
    force: bool = False,
    inputs: Iterable[str | Path | None] = (),
) -> Path:
    """A command's output folder: ``chosen`` (``-o``) as :func:`chosen_folder`, else a fresh
    one named ``default`` (:func:`fresh_folder`): an earlier run's is never replaced."""
    if chosen is not None:
        return chosen_folder(chosen, writes, force=force, inputs=inputs)
    return fresh_folder(default)


def restrict_umask() -> None:
    """Group and others never get write access to what the process makes, whatever writes
    it (ours, python-can's, rerun's, matplotlib's): 022 added to the umask, a stricter one
    kept (077 stays 077)."""
    os.umask(os.umask(0o022) | 0o022)
