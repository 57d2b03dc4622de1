"""The package works installed, away from the checkout: ``pip install`` (not editable) of a
copy of the repository into a fresh venv, then that venv's ``hil demo`` from a folder outside
the checkout, with the shipped DBC, scenario and filter files found inside the install, and
numba's cache in the user's cache folder (a fresh one here), not beside the installed sources.

pip builds with this environment's setuptools (``--no-build-isolation``, ``--no-index``: no
network) and installs the package alone (``--no-deps``); the venv finds the dependencies in
this environment's site-packages through a ``.pth`` line, which adds that folder to the path
after the venv's own and runs none of its ``.pth`` files, so the checkout's editable install
resolves nothing there. numba keys its cache on each source file's path, so the checkout's
cache cannot serve the install: the demo runs interpreted (``HIL_NO_JIT``; compiling every
kernel again took ~200 s of the suite), and one small kernel, compiled by the installed
package, shows where the cache goes.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest
from helpers import REPO

# What the copy leaves out: environments, caches, build leftovers, results.
NOT_COPIED = shutil.ignore_patterns(
    ".git",
    ".venv",
    ".cache",
    "runs",
    "build",
    "*.egg-info",
    "__pycache__",
    ".pytest_cache",
    ".ruff_cache",
    "*.nbi",
    "*.nbc",
)
PROBE = """
import json, os, sys
import estimator, hil, hil.cli, hil.jit, hil.resources, sim_bus
print(json.dumps({
    "modules": {m.__name__: m.__file__ for m in (hil, estimator, sim_bus, hil.cli)},
    "files": [str(p) for p in (hil.resources.DEFAULT_DBC, hil.resources.DEFAULT_PROFILE, hil.resources.SEED_SCENARIO,
                               hil.resources.DEFAULT_FILTER, hil.resources.EXAMPLE_VENDOR_PROFILE,
                               hil.resources.EXAMPLE_CANOPEN_PROFILE)],

    "cache": os.environ["NUMBA_CACHE_DIR"],
    "path": sys.path,
}))
"""


def source_hash(root: Path) -> str:
    """hil.jit's hash of the sources under ``root``."""
    digest = hashlib.sha256()
    for package in ("hil", "estimator", "sim_bus"):
        for path in sorted((root / package).rglob("*.py")):
            digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    """A copy of the repository (the checkout may be edited meanwhile), a fresh venv with the
    copy pip-installed into it, and that venv's site-packages."""
    base = tmp_path_factory.mktemp("install")
    source, venv = base / "source", base / "venv"
    shutil.copytree(REPO, source, ignore=NOT_COPIED)
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    purelib = subprocess.run(
        [str(venv / "bin" / "python"), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    site = Path(purelib)
    (site / "dependencies.pth").write_text(sysconfig.get_path("purelib") + "\n")
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            str(venv / "bin" / "python"),
            "install",
            "-q",
            "--disable-pip-version-check",
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            str(source),
        ],
        capture_output=True,
        text=True,
        cwd=base,
        timeout=300,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    return source, venv, site


def environment(work: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "HIL_NO_JIT", "PYTHONPATH")}
    return {**env, "HOME": str(work / "home"), "XDG_CACHE_HOME": str(work / "xdg"), **extra}


def run_in(work: Path, *cmd: str, timeout: float, **extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        cmd, cwd=work, env=environment(work, **extra), capture_output=True, text=True, timeout=timeout
    )


LOAD_PROFILES = """
from hil.icd.profile import load_profile
from hil.resources import DEFAULT_PROFILE, EXAMPLE_CANOPEN_PROFILE, EXAMPLE_VENDOR_PROFILE
for p in (DEFAULT_PROFILE, EXAMPLE_VENDOR_PROFILE, EXAMPLE_CANOPEN_PROFILE):
    print(len(load_profile(p, "2026-01-01T00:00:00Z").codec.messages))
"""

# One kernel of the installed package compiled and called: numba writes its cache then.
COMPILE_ONE = """
import numpy as np
from hil.physics.quaternion import quat_mul
assert quat_mul(np.array([1.0, 0, 0, 0]), np.array([0.0, 1, 0, 0]))[1] == 1.0
"""


def test_the_install_is_what_runs(installed: tuple[Path, Path, Path], tmp_path: Path) -> None:
    source, venv, site = installed
    done = run_in(tmp_path, str(venv / "bin" / "python"), "-c", PROBE, timeout=60)
    assert done.returncode == 0, done.stderr
    probe = json.loads(done.stdout)
    for name, file in probe["modules"].items():
        assert Path(file).is_relative_to(site), f"{name} imported from {file}, not the install"
    for file in map(Path, probe["files"]):
        assert file.is_relative_to(site) and file.is_file(), file
    assert not any(Path(p).resolve() == REPO for p in probe["path"] if p)
    # Every source file ships, as is (the install also has the data packages' __init__.py).
    for py in (
        p.relative_to(source) for pkg in ("hil", "estimator", "sim_bus") for p in (source / pkg).rglob("*.py")
    ):
        assert (site / py).is_file() and (site / py).read_bytes() == (source / py).read_bytes(), (
            f"{py} not shipped"
        )
    assert Path(probe["cache"]) == tmp_path / "xdg" / "cubesat-hil" / "numba" / source_hash(site)
    assert not (tmp_path / "xdg").exists()  # importing writes no cache
    # each shipped profile loads its database or EDS from the install: the ICD's 8 messages,
    # the vendor's 6, the CANopen node's 3 TPDOs and TIME
    loaded = run_in(tmp_path, str(venv / "bin" / "python"), "-c", LOAD_PROFILES, timeout=120)
    assert loaded.returncode == 0 and loaded.stdout.split() == ["8", "6", "4"], loaded.stdout + loaded.stderr


def test_the_demo_runs_installed_outside_the_checkout(
    installed: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    _, venv, site = installed
    hil = str(venv / "bin" / "hil")  # the console script pip wrote
    done = run_in(tmp_path, hil, "demo", "-d", "60", "--no-rerun", "--json", timeout=600, HIL_NO_JIT="1")
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary
    (run,) = (tmp_path / "runs").iterdir()
    with (run / "estimates.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) > 100
    assert not list((tmp_path / "xdg").rglob("*.nbi"))  # interpreted: nothing compiled
    compiled = run_in(tmp_path, str(venv / "bin" / "python"), "-c", COMPILE_ONE, timeout=300)
    assert compiled.returncode == 0, compiled.stderr
    # numba cached in the (fresh) user cache folder, nothing beside the installed sources.
    assert list((tmp_path / "xdg" / "cubesat-hil" / "numba").glob("*/*/*.nbi"))
    assert not [p for p in site.rglob("*") if p.suffix in (".nbi", ".nbc")]
    # and nothing else but matplotlib's own config folder (made when summary.png is drawn)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["home", "runs", "xdg"]
    assert [p.relative_to(tmp_path) for p in (tmp_path / "home").rglob("*")] == [
        Path("home/.config"),
        Path("home/.config/matplotlib"),
    ]
    assert (run / "summary.png").stat().st_size > 10_000
