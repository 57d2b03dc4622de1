"""The study's filter, bit for bit: `hil demo -d 600 --json --no-rerun` writes the estimates it
wrote when the checksum in tests/data was recorded. A change that moves it changes the study's
filter (or its emulated boards): re-record the checksum only when that is the intent, and say so."""

from __future__ import annotations

import contextlib
import hashlib
import io

from helpers import REPO

from hil.cli import main

DATA = REPO / "tests" / "data" / "demo-600-estimates.sha256"


def test_the_demo_writes_the_recorded_estimates_bit_for_bit(tmp_path):
    out = tmp_path / "demo"
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["demo", "-d", "600", "--json", "--no-rerun", "-o", str(out)]) == 0
    recorded = DATA.read_text().split()[0]
    assert hashlib.sha256((out / "estimates.csv").read_bytes()).hexdigest() == recorded
