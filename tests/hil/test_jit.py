"""Where numba's cache goes (hil/jit.py), each case in a fresh process with its own cache folders.

The default is the user's cache folder, every folder made 0700; a cache that cannot be
written, or that others could write (numba unpickles it), is not used: the run still works,
compiling, with one line on stderr. ``hil --help`` compiles nothing and writes no cache.
"""

from __future__ import annotations

import os
import re
import shutil
import stat
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest
from helpers import REPO

from hil import jit

COMPILE = (  # prints the answer, the cache hits (0: compiled now) and the cache folder
    "import os; from hil.physics.quaternion import quat_mul; import numpy as np; "
    "print(quat_mul(np.array([1., 0, 0, 0]), np.array([1., 0, 0, 0]))); "
    "print(sum(quat_mul.stats.cache_hits.values())); print(os.environ['NUMBA_CACHE_DIR'])"
)
# The hash of the sources, the default folder's name: in each process, as others may be editing
# the sources while the tests run.
HASH = "[0-9a-f]{16}"
DISABLED = "hil: numba cache disabled: "
AS_ROOT = os.geteuid() == 0

pytestmark = pytest.mark.skipif(not jit.JIT_ENABLED, reason="HIL_NO_JIT is set: nothing is compiled")


def environment(tmp_path: Path, **extra: str) -> dict[str, str]:
    """The test's environment without what says where the cache goes (pytest's own process set
    NUMBA_CACHE_DIR when it imported hil.jit), HOME and XDG_CACHE_HOME fresh in tmp_path."""
    env = {
        k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "HIL_NO_JIT", "XDG_CACHE_HOME")
    }
    env["HOME"] = str(tmp_path / "home")
    env["XDG_CACHE_HOME"] = str(tmp_path / "xdg")
    env.update(extra)
    return {k: v for k, v in env.items() if v != ""}  # "" unsets


def run(
    tmp_path: Path, code: str = COMPILE, user: int | None = None, **extra: str
) -> subprocess.CompletedProcess[str]:
    as_user = {} if user is None else {"user": user, "group": user, "extra_groups": []}
    done = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        env=environment(tmp_path, **extra),
        capture_output=True,
        text=True,
        timeout=300,
        **as_user,
    )  # type: ignore[call-overload]
    assert done.returncode == 0, done.stderr
    return done


def can_run_as(user: int, cwd: Path) -> bool:
    """Whether another user can run this environment's Python and import hil from here."""
    try:
        done = subprocess.run(
            [sys.executable, "-c", "import hil.jit"],
            cwd=cwd,
            env=environment(cwd),
            capture_output=True,
            timeout=120,
            user=user,
            group=user,
            extra_groups=[],
        )
    except PermissionError:
        return False
    return done.returncode == 0


def compiled(done: subprocess.CompletedProcess[str]) -> tuple[int, Path]:
    """Checks the compiled function's answer; the number of its cache hits (0: compiled now) and
    the cache folder of that process."""
    answer, hits, folder = done.stdout.splitlines()[-3:]
    assert answer == "[1. 0. 0. 0.]"
    return int(hits), Path(folder)


def set_up(level: str, action: str) -> str:
    """Code that makes the default cache folder and applies ``action`` (on ``target``) to one of
    its levels, then compiles: one process, so one hash of the sources."""
    up = {"hash": 0, "numba": 1, "cubesat-hil": 2}[level]
    return (
        "import os, hil.jit; hil.jit.CACHE_DIR.mkdir(parents=True); "
        f"target = ([hil.jit.CACHE_DIR, *hil.jit.CACHE_DIR.parents])[{up}]; {action}; " + COMPILE
    )


def disabled_line(done: subprocess.CompletedProcess[str]) -> str:
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(DISABLED), done.stderr
    assert lines[0].endswith("; kernels are compiled on every run")
    return lines[0]


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def cache_files(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if p.suffix in (".nbi", ".nbc")] if folder.exists() else []


def in_tree_cache() -> list[Path]:
    """numba's fallback when its cache folder is unusable: __pycache__ beside the source."""
    return sorted((REPO / "hil" / "physics" / "__pycache__").glob("quaternion*.nb[ic]"))


# --- the default: the user's cache folder ------------------------------------------------------


@pytest.mark.parametrize("via", ["XDG_CACHE_HOME", "HOME"])
def test_the_default_cache_is_private_in_the_users_cache_folder(tmp_path: Path, via: str) -> None:
    base = tmp_path / "xdg" if via == "XDG_CACHE_HOME" else tmp_path / "home" / ".cache"
    extra = {} if via == "XDG_CACHE_HOME" else {"XDG_CACHE_HOME": ""}
    (tmp_path / "home").mkdir(mode=0o700)

    first = run(tmp_path, **extra)
    hits, folder = compiled(first)
    assert hits == 0 and first.stderr == ""
    assert folder.parent == base / "cubesat-hil" / "numba" and re.fullmatch(HASH, folder.name)
    for made in (base, base / "cubesat-hil", base / "cubesat-hil" / "numba", folder):
        assert mode(made) == 0o700, made
    assert cache_files(folder), "nothing cached"
    hits, again = compiled(run(tmp_path, **extra))
    assert hits == 1 or again != folder, "the second run compiled again, with the same sources"
    assert not (tmp_path / "__pycache__").exists() and not in_tree_cache()


def test_the_cache_folder_is_what_children_inherit(tmp_path: Path) -> None:
    """ci/vcan/vm.py asks a child for the folder this way; importing hil.jit writes nothing."""
    code = "import os, sys, hil.jit; print(os.environ['NUMBA_CACHE_DIR']); print(any(m.startswith('numba') for m in sys.modules))"
    folder, numba_imported = run(tmp_path, code).stdout.split()
    assert re.fullmatch(re.escape(str(tmp_path / "xdg" / "cubesat-hil" / "numba")) + "/" + HASH, folder)
    assert numba_imported == "False"
    assert not (tmp_path / "xdg").exists()


def test_older_hash_folders_are_dropped_but_the_recent_ones_kept(tmp_path: Path) -> None:
    numba_root = tmp_path / "xdg" / "cubesat-hil" / "numba"
    numba_root.mkdir(parents=True, mode=0o700)
    for p in (tmp_path / "xdg", numba_root.parent):
        p.chmod(0o700)
    olds = [numba_root / f"{i:016x}" for i in range(jit.KEEP + 2)]
    for age, old in enumerate(olds):
        old.mkdir(mode=0o700)
        os.utime(old, (1e9 - age * 1000, 1e9 - age * 1000))  # olds[0] the most recent
    (numba_root / "notes.txt").write_text("not a hash folder: left alone")

    _, folder = compiled(run(tmp_path))
    left = sorted(p.name for p in numba_root.iterdir())
    assert left == sorted([folder.name, "notes.txt", *(p.name for p in olds[: jit.KEEP - 1])])


# --- a cache that cannot be written: compiled on every run, one line ------------------------------


@pytest.fixture
def reachable() -> Iterator[Path]:
    """A fresh folder another user can reach (pytest's tmp_path is inside a private folder)."""
    folder = Path(tempfile.mkdtemp(prefix="hil-test-jit-"))
    folder.chmod(0o711)
    yield folder
    shutil.rmtree(folder)


@pytest.mark.parametrize("how", ["under a file", "read-only folder"])
def test_an_unwritable_cache_still_runs_with_one_line(tmp_path: Path, reachable: Path, how: str) -> None:
    user = None
    if how == "under a file":  # cannot be made, even by root
        (tmp_path / "afile").write_text("")
        folder, reason = tmp_path / "afile" / "numba", "(Not a directory)"
    else:  # mode 0500; root writes into it anyway, so as root the run is another user's
        if AS_ROOT:
            tmp_path, user = reachable, 65534
            if not can_run_as(user, reachable):
                pytest.skip("uid 65534 cannot run this checkout's Python (a clone under a private folder)")
        folder, reason = tmp_path / "ro", "(Permission denied)"
        folder.mkdir(mode=0o500)
        if user is not None:
            os.chown(folder, user, user)
    before = in_tree_cache()
    done = run(tmp_path, NUMBA_CACHE_DIR=str(folder), user=user)
    assert compiled(done)[0] == 0
    assert (
        disabled_line(done) == f"{DISABLED}cannot write {folder} {reason}; kernels are compiled on every run"
    )
    assert not cache_files(tmp_path), "a cache was left behind"
    assert not (tmp_path / "xdg").exists() and not (tmp_path / "home").exists()  # no fallback to them
    assert in_tree_cache() == before  # nor to __pycache__ beside the source


def test_an_unmakeable_default_cache_still_runs_with_one_line(tmp_path: Path) -> None:
    (tmp_path / "xdg").write_text("")  # XDG_CACHE_HOME a file
    done = run(tmp_path)
    assert compiled(done)[0] == 0
    folder = re.escape(str(tmp_path / "xdg" / "cubesat-hil" / "numba")) + "/" + HASH
    assert re.fullmatch(
        f"{DISABLED}cannot write {folder} \\(Not a directory\\); kernels are compiled on every run",
        disabled_line(done),
    )


# --- a cache others could write: refused --------------------------------------------------------


@pytest.mark.parametrize(("level", "bits"), [("cubesat-hil", 0o777), ("numba", 0o770), ("hash", 0o707)])
def test_a_default_cache_folder_others_can_write_is_refused(tmp_path: Path, level: str, bits: int) -> None:
    done = run(tmp_path, set_up(level, f"os.chmod(target, {bits:#o}); print(target)"))
    target = done.stdout.splitlines()[0]
    assert compiled(done)[0] == 0
    assert f"{target} is not safe (group- or world-writable, mode {bits:o})" in disabled_line(done)
    assert mode(Path(target)) == bits  # left as found: the user's to look at
    assert not cache_files(tmp_path / "xdg")


@pytest.mark.skipif(not AS_ROOT, reason="needs root to give a folder to another user")
def test_a_default_cache_folder_owned_by_another_user_is_refused(tmp_path: Path) -> None:
    done = run(tmp_path, set_up("numba", "os.chown(target, 65534, -1)"))
    assert compiled(done)[0] == 0
    numba_root = tmp_path / "xdg" / "cubesat-hil" / "numba"
    assert f"{numba_root} is not safe (owned by uid 65534" in disabled_line(done)
    assert not cache_files(tmp_path / "xdg")


@pytest.mark.parametrize(("bits", "refused"), [(0o777, True), (0o1777, False)])
def test_a_folder_above_the_cache_others_can_write_is_refused_unless_sticky(
    tmp_path: Path, bits: int, refused: bool
) -> None:
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(bits)
    done = run(tmp_path, XDG_CACHE_HOME=str(shared / "xdg"))
    assert compiled(done)[0] == 0
    if refused:
        assert f"{shared} is not safe (world-writable without the sticky bit)" in disabled_line(done)
        assert not any(shared.iterdir()), "made something in it"
    else:
        assert done.stderr == "" and cache_files(shared / "xdg")


# --- NUMBA_CACHE_DIR: the user's choice, used as is, unless world-writable ---------------------------


def test_a_given_cache_folder_is_used_as_is_and_made_private(tmp_path: Path) -> None:
    folder = tmp_path / "mine" / "cache"
    done = run(tmp_path, NUMBA_CACHE_DIR=str(folder))
    assert done.stderr == "" and compiled(done)[1] == folder and cache_files(folder)
    assert mode(folder) == mode(folder.parent) == 0o700
    assert not any(re.fullmatch(HASH, p.name) for p in folder.iterdir())  # no hash folder inside
    assert not (tmp_path / "xdg").exists()


def test_a_given_group_writable_cache_folder_is_respected(tmp_path: Path) -> None:
    folder = tmp_path / "team"
    folder.mkdir()
    folder.chmod(0o2770)  # a team's shared cache: the user's explicit choice
    done = run(tmp_path, NUMBA_CACHE_DIR=str(folder))
    assert done.stderr == "" and cache_files(folder)


def test_a_given_world_writable_cache_folder_is_refused(tmp_path: Path) -> None:
    folder = tmp_path / "open"
    folder.mkdir()
    folder.chmod(0o1777)  # even sticky, like /tmp: anyone could plant a cache entry in it
    done = run(tmp_path, NUMBA_CACHE_DIR=str(folder))
    assert compiled(done)[0] == 0
    assert (
        disabled_line(done)
        == f"{DISABLED}{folder} is not safe (world-writable, mode 1777); kernels are compiled on every run"
    )
    assert not any(folder.iterdir())


# --- `hil --help` compiles nothing --------------------------------------------------------------


@pytest.mark.parametrize("argv", [["--help"], ["demo", "--help"]])
def test_help_compiles_nothing_and_writes_no_cache(tmp_path: Path, argv: list[str]) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "hil", *argv],
        cwd=tmp_path,
        env=environment(tmp_path),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert "usage: hil" in done.stdout
    assert not (tmp_path / "xdg").exists(), "a cache folder was made"


def test_building_the_parser_imports_no_numba(tmp_path: Path) -> None:
    code = (
        "import sys, hil.cli; hil.cli.build_parser(); print(any(m.startswith('numba') for m in sys.modules))"
    )
    assert run(tmp_path, code).stdout.strip() == "False"
    assert not (tmp_path / "xdg").exists(), "a cache folder was made"
