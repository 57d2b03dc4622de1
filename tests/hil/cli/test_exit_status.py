"""Exit statuses: a fault asked for is not a failure; what cannot give an attitude is a user error."""

from __future__ import annotations

import contextlib
import io
import json

from hil.cli import main


def test_a_demo_with_a_fault_asked_for_exits_0_though_frames_were_lost(tmp_path):
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        status = main(["demo", "-d", "60", "--no-rerun", "--json", "-o", str(tmp_path / "d"),
                       "--fault", "loss:sensor=gyro,probability=0.2"])  # fmt: skip
    summary = json.loads(out.getvalue())
    assert sum(summary["bus"]["listener"]["lost"].values()) > 10
    assert status == 0
