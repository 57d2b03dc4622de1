"""The package works installed, away from the checkout: ``pip install`` (not editable) of a
copy of the repository, then ``hil demo`` from a folder outside it, with the checkout on no
path, the shipped DBC, scenario and filter files found inside the install, and numba's cache
in the user's cache folder (a fresh one here), not beside the installed sources.

pip builds with the environment's setuptools (``--no-build-isolation``: no network) into a
``--target`` folder (``--no-deps``: the dependencies are this environment's), which is put
first on the path of a Python started with ``-P -s`` (no current folder, no user site) from
that outside folder: the checkout's editable install stays installed, but resolves nothing
the install folder provides. The demo compiles the kernels (~50 s): numba keys its cache on
each source file's path, so the user's cache of the checkout could not serve anyway (nor is it
the same hash folder: the install also holds the data packages' ``__init__.py``).
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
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
    "files": [str(p) for p in (hil.resources.DEFAULT_DBC, hil.resources.SEED_SCENARIO, hil.resources.DEFAULT_FILTER)],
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
def installed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A copy of the repository (others may be editing the checkout) and its install folder."""
    base = tmp_path_factory.mktemp("install")
    source, site = base / "source", base / "site"
    shutil.copytree(REPO, source, ignore=NOT_COPIED)
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "-q",
            "--disable-pip-version-check",
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            "--target",
            str(site),
            str(source),
        ],
        capture_output=True,
        text=True,
        cwd=base,
        timeout=300,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    return source, site


def environment(work: Path, site: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "HIL_NO_JIT", "PYTHONPATH")}
    return {**env, "PYTHONPATH": str(site), "HOME": str(work / "home"), "XDG_CACHE_HOME": str(work / "xdg")}


def python(work: Path, site: Path, *args: str, timeout: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-P", "-s", *args],
        cwd=work,
        env=environment(work, site),
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_the_install_is_what_runs(installed: tuple[Path, Path], tmp_path: Path) -> None:
    source, site = installed
    done = python(tmp_path, site, "-c", PROBE, timeout=60)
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


def test_the_demo_runs_installed_outside_the_checkout(installed: tuple[Path, Path], tmp_path: Path) -> None:
    _, site = installed
    done = python(tmp_path, site, "-m", "hil", "demo", "-d", "600", "--no-rerun", "--json", timeout=600)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary
    (run,) = (tmp_path / "runs").iterdir()
    with (run / "estimates.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) > 100
    # numba cached in the (fresh) user cache folder, nothing beside the installed sources.
    assert list((tmp_path / "xdg" / "cubesat-hil" / "numba").glob("*/*/*.nbi"))
    assert not [p for p in site.rglob("*") if p.suffix in (".nbi", ".nbc")]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["runs", "xdg"]
