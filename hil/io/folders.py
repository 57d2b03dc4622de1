"""Output folders and files: never clobbered, never written through a link.

- A folder named with ``-o`` is used if it is new or empty; one holding anything is refused
  unless ``force``, and then only the names the command writes are removed first, the rest
  left as found. A default folder gets a fresh name (``runs/demo-<date>-<time>``, then
  ``-2``, ``-3``, …) or, beside an input (replay's ``CAPTURE.replay``), is replaced whole.
- Every output file is made anew (``O_CREAT | O_EXCL | O_NOFOLLOW``): an old regular file of
  that name is removed first, so a hard link's other names keep their content; a symbolic
  link or anything but a regular file in its place is refused, never written through.
- Files are made 0644 and folders 0755 (the umask may narrow them, never widen them: the
  command line adds 022 to it, hil.cli.main).
"""

from __future__ import annotations

import fnmatch
import itertools
import os
import shutil
import stat
from collections.abc import Iterable
from pathlib import Path
from typing import IO, Any

from hil.errors import HilError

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


def open_output(path: str | Path, mode: str = "w", **kwargs: Any) -> IO[Any]:
    """A new file at ``path`` open for writing (``mode`` "w" or "wb", ``kwargs`` as open's),
    made as the module says. An OSError (a full disk, no such folder) is raised as is."""
    p = Path(path)
    _remove_old_file(p)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC
    try:
        fd = os.open(p, flags, FILE_MODE)
    except FileExistsError:  # made by someone else between the removal and now
        raise HilError(f"{p}: appeared while it was being written; left as it is") from None
    return os.fdopen(fd, mode, **kwargs)


def write_output(path: str | Path, text: str) -> None:
    """``text`` (UTF-8) as a new file at ``path`` (:func:`open_output`)."""
    with open_output(path, "w", encoding="utf-8") as f:
        f.write(text)


def claim_output(path: str | Path) -> Path:
    """An empty new file at ``path`` (:func:`open_output`) for a library that writes it by its
    name (python-can's writers, rerun): it then finds a regular file of ours there."""
    open_output(path, "wb").close()
    return Path(path)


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


def replaced_folder(
    path: str | Path, writes: tuple[str, ...], inputs: Iterable[str | Path | None] = ()
) -> Path:
    """A default output folder named after an input (replay's ``CAPTURE.replay`` beside the
    capture): an earlier one is replaced whole, never half overwritten, if it holds only
    what the command writes (``writes``); anything else in it is refused in one line."""
    p = Path(path)
    if os.path.lexists(p):
        if p.is_symlink() or not p.is_dir():
            raise HilError(f"{p}: exists and is not a folder; give -o")
        others = sorted(name for name in os.listdir(p) if not _ours(name, writes))
        if others:
            raise HilError(
                f"{p}: holds {others[0]!r}, which this command does not write; move it, or give -o"
            )
        _refuse_inputs_among(p, writes, inputs)
        # Renamed aside first: the old run's files go together, before any new one is made.
        old = p.with_name(f".{p.name}.old-{os.getpid()}")
        try:
            p.rename(old)
            shutil.rmtree(old)
        except OSError as exc:
            raise HilError(f"{p}: cannot replace the earlier run's folder ({exc.strerror})") from None
    try:
        return _make_folder(p)
    except FileExistsError:
        raise HilError(f"{p}: made by another run meanwhile; give -o") from None


def output_folder(
    chosen: str | Path | None,
    default: str | Path,
    writes: tuple[str, ...],
    *,
    force: bool = False,
    replace_default: bool = False,
    inputs: Iterable[str | Path | None] = (),
) -> Path:
    """A command's output folder: ``chosen`` (``-o``) as :func:`chosen_folder`, else
    ``default``, fresh (:func:`fresh_folder`) or, with ``replace_default``, replaced whole
    (:func:`replaced_folder`)."""
    if chosen is not None:
        return chosen_folder(chosen, writes, force=force, inputs=inputs)
    if replace_default:
        return replaced_folder(default, writes, inputs)
    return fresh_folder(default)


def restrict_umask() -> None:
    """Group and others never get write access to what the process makes, whatever writes
    it (ours, python-can's, rerun's, matplotlib's): 022 added to the umask, a stricter one
    kept (077 stays 077)."""
    os.umask(os.umask(0o022) | 0o022)
