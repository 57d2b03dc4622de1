"""A truth that is another run's is refused, not scored on the part that overlaps (the issue
"A team's first hour": noobc-600's truth for the 1,200 s capture gave metrics on half of it)."""

from __future__ import annotations

import numpy as np
import pytest

from hil.app.replay import replay_capture, truth_coverage
from hil.cli import main
from hil.config.filter import load_filter
from hil.errors import HilError


@pytest.mark.parametrize(
    ("rows", "truth", "share"),
    [
        ((0, 100), (0, 100), 1.0),
        ((0, 100), (0, 50), 0.5),
        ((0, 100), (-10, 95), 0.95),
        ((50, 60), (0, 10), 0.0),
    ],
)
def test_the_coverage_is_the_share_of_the_estimates_span_the_truth_spans(rows, truth, share):
    assert truth_coverage(np.array(rows, float), np.array(truth, float)) == pytest.approx(share)


def test_a_truth_covering_half_the_capture_is_refused_naming_both_spans(tmp_path):
    assert main(["emulate", "-i", "virtual", "-d", "60", "--record", str(tmp_path / "long.log")]) == 0
    assert main(["emulate", "-i", "virtual", "-d", "20", "--record", str(tmp_path / "short.log")]) == 0
    with pytest.raises(HilError) as err:
        replay_capture(
            tmp_path / "long.log",
            load_filter(),
            truth_csv=tmp_path / "short.log.truth.csv",
            out=tmp_path / "out",
            rerun_target=None,
        )
    text = str(err.value)
    assert (
        "the truth covers mission time 0–20 s, the estimates" in text and "(33 % of them): no metrics" in text
    )
    # its own truth is scored
    done = replay_capture(tmp_path / "long.log", load_filter(), out=tmp_path / "own", rerun_target=None)
    assert done.accuracy is not None
