"""The study's filter, bit for bit: `hil demo -d 600 --json --no-rerun` writes the estimates it
wrote when the checksum in tests/data was recorded. A change that moves it changes the study's
filter (or its emulated boards): re-record the checksum only when that is the intent, and say so.

The last bits depend on the CPU's vector instructions (numpy dispatches its transcendental
functions by them, and numba compiles for the host), so a checksum is recorded per x86
microarchitecture level as numpy reports it: the same code gives 008fd731… on an AVX-512
machine and 02ad0064… on an AVX2 one."""

from __future__ import annotations

import contextlib
import hashlib
import io

import pytest
from helpers import REPO
from numpy._core._multiarray_umath import __cpu_features__

from hil.cli import main

DATA = REPO / "tests" / "data" / "demo-600-estimates.sha256"


def cpu_level() -> str:
    """The highest x86-64 microarchitecture level numpy finds here (X86_V2, X86_V3, X86_V4)."""
    levels = [name for name in ("X86_V2", "X86_V3", "X86_V4") if __cpu_features__.get(name)]
    return levels[-1] if levels else "other"


def test_the_demo_writes_the_recorded_estimates_bit_for_bit(tmp_path):
    recorded = dict(line.split()[1::-1] for line in DATA.read_text().splitlines() if line.strip())
    level = cpu_level()
    if level not in recorded:
        pytest.skip(f"no checksum recorded for an {level} CPU in {DATA.name}")
    out = tmp_path / "demo"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["demo", "-d", "600", "--json", "--no-rerun", "-o", str(out)]) == 0
    # the numbers as they were recorded: without the text columns (mode_name, flag_names) at the end
    lines = (out / "estimates.csv").read_text(encoding="utf-8").splitlines()
    assert lines[0].endswith(",mode_name,flag_names")
    numbers = "".join(line.rsplit(",", 2)[0] + "\n" for line in lines)
    assert hashlib.sha256(numbers.encode()).hexdigest() == recorded[level]
