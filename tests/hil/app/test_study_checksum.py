"""The study's filter, bit for bit: `hil demo -d 600 --json --no-rerun` writes the estimates it
wrote when the checksums in tests/data were recorded. A change that moves it changes the study's
filter (or its emulated boards): re-record the checksums only when that is the intent, and say so.

The checksums are of the versions of numpy, scipy, numba and llvmlite in requirements.lock, the
packages whose arithmetic the estimates are: with other versions installed the test is skipped,
naming them (`python3 dev.py test` installs the lock's). An update of the lock that moves one of
them may move the bits: then run the tree before the update under the new lock, and replace the
checksums with what it writes (dev.py no longer installs the versions of the old ones).

With those versions the last bits still depend on the machine (numpy dispatches its
transcendental functions by the CPU's vector instructions and numba compiles for the host), and
not by any one flag: the same code gave 008fd731… on an Intel AVX-512 machine, 02ad0064… on an
AVX2 one and on an AMD Zen 5 with AVX-512. So every checksum recorded is one the unchanged filter
writes somewhere, and the demo must write one of them; a change to the filter writes none. On a
new machine whose rounding is a third kind, run the tree before the change there and add its
checksum with the machine's name."""

from __future__ import annotations

import contextlib
import hashlib
import io
from importlib.metadata import version

import pytest
from helpers import REPO
from lockfile import LOCK, locked_requirements, pinned_version
from packaging.version import Version

from hil.cli import main

DATA = REPO / "tests" / "data" / "demo-600-estimates.sha256"
ARITHMETIC = ("numpy", "scipy", "numba", "llvmlite")  # the packages that compute the estimates


def versions_not_locked() -> list[str]:
    """Each of ARITHMETIC installed at a version other than the lock's, as `name installed (locked)`."""
    locked = locked_requirements(LOCK.read_text(encoding="utf-8"))
    return [
        f"{name} {version(name)} (locked {pinned_version(locked[name])})"
        for name in ARITHMETIC
        if Version(version(name)) != Version(pinned_version(locked[name]))
    ]


def test_the_demo_writes_the_recorded_estimates_bit_for_bit(tmp_path):
    if unlocked := versions_not_locked():
        pytest.skip(f"the checksums are of {LOCK.name}'s versions; installed: {', '.join(unlocked)}")
    recorded = {line.split()[0] for line in DATA.read_text().splitlines() if line.strip()}
    out = tmp_path / "demo"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["demo", "-d", "600", "--json", "--no-rerun", "-o", str(out)]) == 0
    # the numbers as they were recorded: without the text columns (mode_name, flag_names) at the end
    lines = (out / "estimates.csv").read_text(encoding="utf-8").splitlines()
    assert lines[0].endswith(",mode_name,flag_names")
    numbers = "".join(line.rsplit(",", 2)[0] + "\n" for line in lines)
    written = hashlib.sha256(numbers.encode()).hexdigest()
    assert written in recorded, f"{written} is none of the checksums in {DATA.name}"
