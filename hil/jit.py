"""Optional numba compilation for the physics and filter kernels.

The maths stays plain numpy so it reads (and tests) as ordinary Python; `jit`
compiles it with numba when available. Set ``HIL_NO_JIT=1`` to run everything
interpreted, e.g. to step through it in a debugger.

Compiled code is cached on disk so a second run pays no compile time. numba keys
a function's cache on its own file only, so a kernel that calls a changed
function in another file would load a stale copy; the cache therefore lives in a
folder named by a hash of every source file of the project, in the user's cache
folder: ``platformdirs.user_cache_dir("cubesat-hil")/numba/<hash>`` (on Linux
``~/.cache/cubesat-hil/numba/<hash>``, or under ``$XDG_CACHE_HOME``). The few most
recently used hash folders are kept (two checkouts at different commits do not
evict each other at every run), older ones are deleted.

numba unpickles what it finds in the cache, so whoever can write the cache can run
code in our process. Every folder made for it is made mode 0700, and the cache is
not used (kernels are compiled on every run, with one line on stderr saying why)
if it cannot be written, or if one of its folders is not owned by the user or is
group- or world-writable, or if a folder above it is writable by others (world-
writable without the sticky bit, or owned by another user than the user or root).

``NUMBA_CACHE_DIR``, when set, wins and is used as is (no hash folder, nothing
deleted): it is the user's explicit choice, so it may be group-writable or owned by
someone else (a shared cache), but a world-writable one is refused. The chosen
folder is put in ``os.environ["NUMBA_CACHE_DIR"]`` at import, so child processes
use the same one.

Importing this module reads the sources (for the hash) and writes nothing; the
folder is made, checked and tried when the first function is decorated, and numba
is imported then too.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import stat
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from platformdirs import user_cache_dir

F = TypeVar("F", bound=Callable[..., object])

JIT_ENABLED = not os.environ.get("HIL_NO_JIT")
_ROOT = Path(__file__).resolve().parents[1]
APP = "cubesat-hil"
KEEP = 4  # hash folders kept: the current one and the three most recently used others
_POSIX = hasattr(os, "geteuid")  # elsewhere (Windows) the folder's access control is left to the system


def _source_hash() -> str:
    digest = hashlib.sha256()
    for package in ("hil", "estimator", "sim_bus"):
        for path in sorted((_ROOT / package).rglob("*.py")):
            digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _user_cache_root() -> Path:
    """The user's cache folder for the project (``~/.cache/cubesat-hil`` on Linux)."""
    return Path(os.path.abspath(user_cache_dir(APP, appauthor=False)))


def default_cache_dir() -> Path:
    """Where the numba cache goes when ``NUMBA_CACHE_DIR`` is not set."""
    return _user_cache_root() / "numba" / _source_hash()


class _Unusable(Exception):
    """The cache folder cannot or must not be used; the message says why."""


def _oserror(path: Path, exc: OSError) -> _Unusable:
    return _Unusable(f"cannot write {path} ({exc.strerror or exc})")


def _make_private(path: Path) -> list[Path]:
    """Make ``path`` and any missing folder above it, each mode 0700; the folders made."""
    missing = []
    here = path
    while not os.path.lexists(here) and here.parent != here:
        missing.append(here)
        here = here.parent
    made = []
    for folder in reversed(missing):
        try:
            folder.mkdir(mode=0o700)
        except FileExistsError:  # made meanwhile by another process: checked below like any other
            continue
        except OSError as exc:
            raise _oserror(path, exc) from exc
        os.chmod(folder, 0o700)  # mkdir's mode is masked by the umask, which could take the owner's bits
        made.append(folder)
    return made


def _check_ours(folder: Path) -> None:
    """A folder of the cache: owned by the user, writable by nobody else."""
    st = os.stat(folder)
    if not stat.S_ISDIR(st.st_mode):
        raise _Unusable(f"cannot write {folder} (Not a directory)")
    if not _POSIX:
        return
    if st.st_uid != os.geteuid():
        raise _Unusable(f"{folder} is not safe (owned by uid {st.st_uid}, not {os.geteuid()})")
    if st.st_mode & 0o022:
        raise _Unusable(f"{folder} is not safe (group- or world-writable, mode {stat.S_IMODE(st.st_mode):o})")


def _check_above(folder: Path) -> None:
    """A folder above the cache: nobody else can rename or replace what is in it."""
    st = os.stat(folder)
    if not _POSIX:
        return
    if st.st_uid not in (os.geteuid(), 0):
        raise _Unusable(f"{folder} is not safe (owned by uid {st.st_uid}, not {os.geteuid()} or root)")
    if st.st_mode & 0o002 and not st.st_mode & stat.S_ISVTX:
        raise _Unusable(f"{folder} is not safe (world-writable without the sticky bit)")


def _try_write(folder: Path) -> None:
    try:  # what numba's own locator tries: a folder can look writable and not be (a read-only mount)
        tempfile.TemporaryFile(dir=folder).close()
    except OSError as exc:
        raise _oserror(folder, exc) from exc


def _drop_old(numba_root: Path, current: Path) -> None:
    """Delete all but the KEEP most recently used hash folders (the current one always kept)."""
    os.utime(current)  # "used now", for the next clean-up
    others = [
        p
        for p in numba_root.iterdir()
        if p != current
        and p.is_dir()
        and not p.is_symlink()
        and len(p.name) == 16
        and all(c in "0123456789abcdef" for c in p.name)
    ]
    others.sort(key=lambda p: p.stat().st_mtime, reverse=True)
    for old in others[KEEP - 1 :]:
        shutil.rmtree(old, ignore_errors=True)


def _prepare_default(folder: Path) -> None:
    root = _user_cache_root()
    try:
        for above in Path(os.path.realpath(root)).parents:  # before making anything in them
            if os.path.lexists(above):  # the missing ones are made below, private
                _check_above(above)
        made = _make_private(folder)
        for ours in (root, root / "numba", folder):
            _check_ours(ours)
    except OSError as exc:
        raise _oserror(folder, exc) from exc
    _try_write(folder)
    try:
        if made:  # a new hash folder: the time to drop old ones
            _drop_old(root / "numba", folder)
        else:
            os.utime(folder)
    except OSError:
        pass  # the clean-up is best effort


def _prepare_given(folder: Path) -> None:
    _make_private(folder)
    try:
        st = os.stat(folder)
    except OSError as exc:
        raise _oserror(folder, exc) from exc
    if stat.S_ISDIR(st.st_mode) and st.st_mode & 0o002:
        raise _Unusable(f"{folder} is not safe (world-writable, mode {stat.S_IMODE(st.st_mode):o})")
    _try_write(folder)


def _chosen() -> tuple[Path, bool]:
    """The cache folder, and whether it is the default one (full checks, clean-up)."""
    default = default_cache_dir()
    given = os.environ.get("NUMBA_CACHE_DIR")
    if not given:  # unset, or empty, which numba reads as unset
        return default, True
    # A parent process's default reaches its children through the environment: still the default.
    return Path(given), os.path.abspath(given) == str(default)


CACHE_DIR: Path | None = None  # the folder in use; None when not compiling (HIL_NO_JIT)
_IS_DEFAULT = False
_cache_ok: bool | None = None  # decided at the first decoration


def cache_enabled() -> bool:
    """Make and check the cache folder (once per process): whether numba may cache in it. When
    not, one line on stderr says why."""
    global _cache_ok
    if _cache_ok is None:
        assert CACHE_DIR is not None
        try:
            (_prepare_default if _IS_DEFAULT else _prepare_given)(CACHE_DIR)
            _cache_ok = True
        except _Unusable as why:
            print(f"hil: numba cache disabled: {why}; kernels are compiled on every run", file=sys.stderr)
            _cache_ok = False
    return _cache_ok


_njit: Callable[..., Any] | None = None


def _keep_going_when_a_save_fails() -> None:
    """A compiled kernel that cannot be saved (a full disk, a file-size limit) is said once and
    the run goes on with it in memory: numba raises the OSError through the first call, which
    would end the run with a write error naming no file of the user's."""
    from numba.core import caching

    save = caching.Cache.save_overload
    said = False

    def save_or_say(self: Any, sig: Any, data: Any) -> None:
        nonlocal said
        try:
            save(self, sig, data)
        except OSError as exc:
            if not said:
                said = True
                print(
                    f"hil: numba cache: a compiled kernel not saved in {CACHE_DIR} "
                    f"({exc.strerror or exc}); it is compiled again next run",
                    file=sys.stderr,
                )

    caching.Cache.save_overload = save_or_say  # type: ignore[method-assign]


def _compiler(**options: object) -> Callable[[F], F]:
    global _njit
    if _njit is None:
        os.environ["NUMBA_CACHE_DIR"] = str(CACHE_DIR)
        from numba import njit
        from numba.core import config

        config.reload_config()  # numba imported before us would have read the environment without it
        _keep_going_when_a_save_fails()
        _njit = njit
    # error_model="numpy": a float division by zero gives inf or NaN as numpy does, where
    # numba's default raises ZeroDivisionError, which inside the service's per-frame loop
    # would take the service down on one degenerate state; the loop checks for non-finite
    # states instead and resets the filter. cache=True must be decided here: numba looks
    # for a usable cache folder when decorating, and without one it falls back to
    # __pycache__ beside the source or its own user-wide folder, or raises.
    return _njit(cache=cache_enabled(), error_model="numpy", **options)  # type: ignore[no-any-return]


if JIT_ENABLED:
    CACHE_DIR, _IS_DEFAULT = _chosen()
    os.environ["NUMBA_CACHE_DIR"] = str(CACHE_DIR)  # set once; child processes inherit it

    def jit(fn: F) -> F:
        """Compile ``fn`` in nopython mode, cached on disk."""
        return _compiler()(fn)

    def inline(fn: F) -> F:
        """:func:`jit`, and inlined into compiled callers at numba's IR level. For the small
        pieces of the per-frame path: a call that passes arrays, or takes a view, costs
        ~20 ns of reference counting unless numba can see through it; inlined, those pairs
        are pruned (docs/performance.md#filter-steps)."""
        return _compiler(inline="always")(fn)
else:

    def jit(fn: F) -> F:
        return fn

    inline = jit
