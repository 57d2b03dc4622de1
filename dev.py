#!/usr/bin/env python3
"""Set-up and the project's commands, on a machine that has only Python 3.11 or newer.

    python3 dev.py demo [ARGS]    # the main job: `hil demo` on the in-process virtual bus
    python3 dev.py test [ARGS]    # the test suite (pytest)
    python3 dev.py test-vcan      # the vcan suite on a real vcan0 (in a QEMU VM if need be)
    python3 dev.py fuzz [SECONDS] # each fuzz target for SECONDS (default 600): tests/fuzz/
    python3 dev.py hil ARGS       # any `hil` command
    python3 dev.py lint           # ruff check, ruff format --check, lint-imports (the layers)
    python3 dev.py python ARGS    # the environment's Python (e.g. -m hil.cli.tune_validation)

The first run makes `.venv/` and installs into it the locked dependencies and test extras
(`requirements.lock`, every file checked against its hash), then the project, editable; later
runs reuse it until `pyproject.toml` or `requirements.lock` changes (docs/development.md#the-lock).
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
STAMP = VENV / ".dev-stamp"
LOCK = ROOT / "requirements.lock"
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")


def _wanted_stamp() -> str:
    return hashlib.sha256((ROOT / "pyproject.toml").read_bytes() + LOCK.read_bytes()).hexdigest()


def ensure_env() -> None:
    if sys.version_info < (3, 11):  # noqa: UP036 - dev.py runs before any environment exists
        sys.exit(f"dev.py: Python 3.11 or newer is needed, this is {sys.version.split()[0]}")
    if STAMP.exists() and STAMP.read_text() == _wanted_stamp():
        return
    if not (BIN / "python").exists():
        print(f"dev.py: creating {VENV.relative_to(ROOT)}/", file=sys.stderr)
        venv.EnvBuilder(with_pip=True).create(VENV)
    print("dev.py: installing the project and its dependencies from requirements.lock", file=sys.stderr)
    pip = [str(BIN / "python"), "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "install", "--upgrade", "pip"], check=True)
    subprocess.run([*pip, "install", "--require-hashes", "-r", str(LOCK)], check=True)
    # the project alone: its dependencies are the lock's, and its build uses the lock's setuptools
    subprocess.run([*pip, "install", "--no-deps", "--no-build-isolation", "-e", str(ROOT)], check=True)
    checked = subprocess.run([*pip[:-1], "check"], capture_output=True, text=True)  # not -q: it says what
    if checked.returncode:  # e.g. a dependency of pyproject.toml the lock lacks
        sys.exit(
            f"{checked.stdout}dev.py: requirements.lock does not fit pyproject.toml: update it (docs/development.md)"
        )
    STAMP.write_text(_wanted_stamp())


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    command, rest = argv[0], argv[1:]
    programs = {
        "demo": [str(BIN / "hil"), "demo", *rest],
        "test": [str(BIN / "python"), "-m", "pytest", *rest],
        "test-vcan": [sys.executable, str(ROOT / "ci" / "vcan" / "vm.py"), *rest],
        "fuzz": [str(BIN / "python"), str(ROOT / "tests" / "fuzz" / "fuzz_run.py"), *rest],
        "hil": [str(BIN / "hil"), *rest],
        "lint": [str(BIN / "ruff"), "check", ".", *rest],
        "format-check": [str(BIN / "ruff"), "format", "--check", ".", *rest],
        "lint-imports": [str(BIN / "lint-imports"), "--no-logo"],  # pyproject's [tool.importlinter]
        "python": [str(BIN / "python"), *rest],
    }
    if command not in programs:
        print(f"dev.py: unknown command {command!r} (expected one of {', '.join(programs)})", file=sys.stderr)
        return 2
    ensure_env()
    os.chdir(ROOT)
    if command == "lint":  # all three always run; any failing fails
        statuses = [subprocess.call(programs[p]) for p in ("lint", "format-check", "lint-imports")]
        return next((s for s in statuses if s), 0)
    return subprocess.call(programs[command])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
