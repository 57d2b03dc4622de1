"""A truth file is checked as it is read: the columns the metrics need, finite values,
strictly increasing time and unit quaternions; anything else is one line naming the file and
the line (before: an IndexError or KeyError traceback, or metrics of NaN with exit status 0)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import run_hil

from hil.cli import main
from hil.errors import HilError
from hil.io.truth_file import TRUTH_COLUMNS, read_truth


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    """Thirty seconds of the seed scenario: cap.log and its truth, cap.log.truth.csv."""
    folder = tmp_path_factory.mktemp("truth")
    assert main(["emulate", "-i", "virtual", "-d", "30", "-r", str(folder / "cap.log")]) == 0
    return folder


def _rows(run: Path) -> tuple[str, list[str]]:
    header, *rows = (run / "cap.log.truth.csv").read_text().splitlines()
    return header, rows


def _write(path: Path, header: str, rows: list[str]) -> Path:
    path.write_text("\n".join([header, *rows]) + "\n")
    return path


def _with(row: str, column: str, value: str) -> str:
    cells = row.split(",")
    cells[TRUTH_COLUMNS.index(column)] = value
    return ",".join(cells)


def _without(line: str, column: str) -> str:
    cells = line.split(",")
    del cells[TRUTH_COLUMNS.index(column)]
    return ",".join(cells)


def hostile(run: Path, tmp_path: Path, kind: str) -> tuple[Path, str]:
    """A truth file broken one way, and what its error says."""
    header, rows = _rows(run)
    path = tmp_path / f"{kind}.truth.csv"
    if kind == "all NaN":
        _write(path, header, [",".join(["nan"] * len(TRUTH_COLUMNS))] * 50)
        return path, f"{path}, line 2: t_s = nan (a truth is finite)"
    if kind == "backwards":
        _write(path, header, rows[::-1])
        return (
            path,
            f"{path}, line 3: t_s 29.9 is not after the previous row's 30 (line 2); time must increase",
        )
    if kind == "duplicated":
        _write(path, header, [r for r in rows for _ in (0, 1)])
        return path, f"{path}, line 3: t_s 0 is not after the previous row's 0 (line 2); time must increase"
    if kind == "missing a column":
        _write(path, _without(header, "omega_y_rad_s"), [_without(r, "omega_y_rad_s") for r in rows])
        return path, f"{path}, line 1: not a truth file (no column 'omega_y_rad_s'"
    if kind == "a column twice":
        _write(path, header + ",q0", [r + ",1" for r in rows])
        return path, f"{path}, line 1: column 'q0' twice"
    if kind == "an infinite value":
        _write(path, header, [*rows[:9], _with(rows[9], "omega_x_rad_s", "inf"), *rows[10:]])
        return path, f"{path}, line 11: omega_x_rad_s = inf (a truth is finite)"
    if kind == "a zero quaternion":
        zero = _with(_with(_with(_with(rows[4], "q0", "0"), "q1", "0"), "q2", "0"), "q3", "0")
        _write(path, header, [*rows[:4], zero, *rows[5:]])
        return path, f"{path}, line 6: q0..q3 of norm 0, not a unit quaternion"
    if kind == "a short row":
        _write(path, header, [*rows[:4], rows[4].rsplit(",", 1)[0], *rows[5:]])
        return path, f"{path}, line 6: {len(TRUTH_COLUMNS) - 1} fields, the header has {len(TRUTH_COLUMNS)}"
    if kind == "non-UTF-8":
        path.write_bytes((header + "\n" + "\n".join(rows[:100]) + "\n").encode() + b"\xff\n")
        return path, f"{path}, line 102: not UTF-8 text (byte 0xff at column 1)"
    raise AssertionError(kind)


KINDS = [
    "all NaN",
    "backwards",
    "duplicated",
    "missing a column",
    "a column twice",
    "an infinite value",
    "a zero quaternion",
    "a short row",
    "non-UTF-8",
]


@pytest.mark.parametrize("kind", KINDS)
def test_a_broken_truth_file_is_one_error_naming_its_line(run, tmp_path, kind):
    path, said = hostile(run, tmp_path, kind)
    with pytest.raises(HilError) as exc:
        read_truth(path)
    assert str(exc.value).startswith(said), exc.value


@pytest.mark.parametrize("kind", ["all NaN", "backwards", "missing a column"])
def test_replay_with_a_broken_truth_file_is_one_line_and_exit_status_2(run, tmp_path, kind):
    path, said = hostile(run, tmp_path, kind)
    got = run_hil("replay", run / "cap.log", "-t", path, "--rerun", "none", "-o", tmp_path / "out")
    assert said in got.one_line_error("replay", path)


def test_a_good_truth_file_reads_whole_and_a_cut_one_up_to_its_last_row(run, tmp_path):
    whole = read_truth(run / "cap.log.truth.csv")
    assert set(TRUTH_COLUMNS) <= set(whole) and len(whole["t_s"]) == 301
    text = (run / "cap.log.truth.csv").read_text()
    cut = tmp_path / "cut.truth.csv"
    cut.write_text(text[: len(text) // 2 + 7])  # mid-row, no newline: the row a crash cut
    part = read_truth(cut)
    np.testing.assert_array_equal(part["q0"], whole["q0"][: len(part["q0"])])


def test_a_truth_written_to_a_full_disk_is_one_line_naming_it(tmp_path):
    """Before: "hil emulate: error: No space left on device", no file named."""
    full = tmp_path / "full.truth.csv"
    got = run_hil(
        "emulate", "-i", "virtual", "-d", "20", "--truth", full, timeout_s=120, max_file_bytes=20_000
    )
    assert got.one_line_error("emulate", full) == f"hil emulate: error: {full}: File too large"


@pytest.mark.parametrize("suffix", [".log", ".blf"])
def test_a_recording_to_a_full_disk_is_one_line_naming_it_and_its_bus_is_shut(tmp_path, suffix):
    """Before: no file named, and the recorder's bus left open ("VirtualBus was not properly
    shut down", a second line)."""
    full = tmp_path / f"full{suffix}"
    got = run_hil("emulate", "-i", "virtual", "-d", "60", "-r", full, timeout_s=120, max_file_bytes=20_000)
    # the recording or its truth beside it, whichever outgrows the limit first
    assert got.one_line_error("emulate", full) in (
        f"hil emulate: error: {name}: File too large" for name in (full, f"{full}.truth.csv")
    )
