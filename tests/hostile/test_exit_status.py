"""Runs that give no attitude exit 2 with why, in the user's terms (docs/cli.md, exit
statuses): every magnetometer reading refused (saturated, zero, 1 LSB, a repeated SEQ), every
stamp beyond any clock or running backwards, a bus that sends nothing; a tuning that has
nothing to score writes no filter file. No numpy or matplotlib warning reaches the terminal.
The captures are a real run's frames re-encoded valid (CRC made anew) with the fault."""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import can
import numpy as np
import pytest
from helpers import emulate_to_capture, run_hil
from profile_reencode import MAG_FIELD, icd_crc, rewrite_readings

from estimator.rows import N_ROW, ROW
from estimator.tune_report import innovation_autocorrelation
from hil.config.scenario import with_overrides

SEQ_BYTE = 6  # the ICD's counter in a sensor frame (dbc/adcs.dbc)


@pytest.fixture(scope="module")
def run(seed, codec, tmp_path_factory) -> Path:
    """A 20 s run of the emulator recorded to a candump .log (its truth beside it)."""
    sc = with_overrides(seed, simulation={"duration_s": 20.0})
    return emulate_to_capture(sc, codec, tmp_path_factory.mktemp("exit"), "run")[1]


def mag_frames(capture: Path) -> int:
    with can.LogReader(capture) as reader:
        return sum(1 for m in reader if m.arbitration_id == MAG_FIELD)


def restamped(src: Path, dst: Path, stamps) -> Path:
    """``src``'s lines with new stamps (``stamps(old stamps)``), written as text: python-can's
    writer would not write a stamp earlier than the one before."""
    lines = src.read_text(encoding="utf-8").splitlines()
    old = np.array([float(x[1 : x.index(")")]) for x in lines])
    new = stamps(old)
    dst.write_text("".join(f"({t:f}){x[x.index(')') + 1 :]}\n" for t, x in zip(new, lines, strict=True)))
    return dst


def constant_seq(src: Path, dst: Path) -> Path:
    """Every MAG_FIELD frame with the first one's counter, its CRC made anew: a board resending."""
    with can.LogReader(src) as reader, can.Logger(dst) as writer:
        for m in reader:
            if m.arbitration_id == MAG_FIELD:
                data = bytearray(m.data)
                data[SEQ_BYTE] = 5
                data[7] = icd_crc(MAG_FIELD, data)
                m.data = data
            writer.on_message_received(m)
    return dst


def no_estimate_line(capture: Path, tmp_path: Path) -> str:
    """``hil replay`` of a capture that gives no attitude: exit 2, one error line and nothing
    but the clock's line besides (no warning, no traceback); that line's why."""
    out = tmp_path / "out"
    done = run_hil("replay", capture, "-o", out, "--rerun", "none")
    said = [x for x in done.err.splitlines() if not x.startswith("hil replay: clock:")]
    assert done.rc == 2 and len(said) == 1, done
    prefix = f"hil replay: error: {capture}: no estimate at all: every MAG_FIELD reading refused: "
    assert said[0].startswith(prefix), said[0]
    assert (out / "summary.json").is_file()
    return said[0].removeprefix(prefix)


def test_every_magnetometer_reading_saturated(run, tmp_path):
    capture = tmp_path / "sat.log"
    rewrite_readings(run, capture, MAG_FIELD, lambda t, b: np.full(3, 1e6))  # clamped to the rail
    why = no_estimate_line(capture, tmp_path)
    assert why == f"{mag_frames(run)} saturated at 163.835 µT; is the magnetometer's range or scale right?"


@pytest.mark.parametrize(("field", "said"), [(0.0, "0"), (0.005, "0.005")])
def test_every_magnetometer_reading_zero_or_one_lsb(run, tmp_path, field, said):
    capture = tmp_path / "small.log"
    rewrite_readings(run, capture, MAG_FIELD, lambda t, b: np.array([field, 0.0, 0.0]))
    why = no_estimate_line(capture, tmp_path)
    assert why.startswith(
        f"{mag_frames(run)} outside the field a magnetometer can read, 10–100 µT, the last |B| {said} µT; "
        "is the magnetometer's unit, scale or calibration right"
    ), why


def test_every_magnetometer_frame_with_one_seq(run, tmp_path):
    why = no_estimate_line(constant_seq(run, tmp_path / "seq.log"), tmp_path)
    assert why == (
        f"{mag_frames(run) - 1} frames repeating the counter (SEQ) of the one before; "
        "is a board resending one frame?"
    )


def test_every_stamp_shifted_by_1e20(run, tmp_path):
    why = no_estimate_line(restamped(run, tmp_path / "far.log", lambda t: t + 1e20), tmp_path)
    assert re.match(r"\d+ readings waiting for a clock \(the \d+ OBC_TIME frames refused as one\)", why), why


def test_stamps_running_backwards_give_no_estimate_and_no_warning(run, tmp_path):
    """Each frame stamped before the one before: the filter's first estimate, and no other."""
    why = no_estimate_line(restamped(run, tmp_path / "back.log", lambda t: t[::-1]), tmp_path)
    assert re.match(r"\d+ readings stamped before the reading before them; are the capture's stamps", why), (
        why
    )


def test_a_live_run_that_received_nothing_says_so(tmp_path):
    done = run_hil(
        "estimate", "-i", "virtual", "-c", "hostile-quiet", "-d", "1", "-o", tmp_path / "o", "--rerun", "none"
    )
    errors = [x for x in done.err.splitlines() if "error" in x or "Warning" in x or "Traceback" in x]
    assert done.rc == 2 and errors == [
        "hil estimate: error: no estimate at all: no frame received: is the bus the boards' "
        "(its interface, channel and bitrate)?"
    ], done


def test_tune_over_a_capture_without_mag_frames_refuses_before_any_folder(run, tmp_path):
    capture = tmp_path / "nomag.log"
    capture.write_text(
        "".join(x for x in run.read_text(encoding="utf-8").splitlines(keepends=True) if " 0B0#" not in x)
    )
    out = tmp_path / "tuned"
    done = run_hil("tune", capture, "-t", f"{run}.truth.csv", "--workers", "1", "-o", out, "--no-progress")
    done.one_line_error("tune", f"{capture}: no MAG_FIELD frame accepted: nothing to tune the filter on")
    assert not out.exists()


def test_tune_that_scores_nothing_writes_no_filter_and_no_warning(run, tmp_path):
    """A 20 s capture, a 300 s burn-in: no update is scored by any candidate."""
    out = tmp_path / "tuned"
    done = run_hil(
        "tune", run, "--objective", "nll", "--method", "manual", "--workers", "1",
        "-o", out, "--no-progress",
    )  # fmt: skip
    line = done.one_line_error("tune", "nothing scored: nll has no value at any of the")
    assert "within --burn-in 300 s: a shorter --burn-in?; no filter file written" in line
    assert not (out / "filter.toml").exists() and not (out / "tune.json").exists()


def test_the_autocorrelation_of_nothing_scored_is_nan_without_a_warning():
    rows = np.zeros((5, N_ROW))
    rows[:, ROW.t_s] = np.arange(5.0)  # all within the burn-in
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert np.isnan(innovation_autocorrelation(rows, 300.0, 1)).all()
        rows[:, ROW.hypotheses] = 1.0  # scored, its innovations all zero: no variance
        assert np.isnan(innovation_autocorrelation(rows, 0.0, int(rows[0, ROW.kind]))).all()


def test_tune_for_armse_without_any_truth_refuses_before_any_folder(run, tmp_path):
    capture = tmp_path / "alone.log"
    capture.write_bytes(run.read_bytes())  # no truth beside it
    out = tmp_path / "tuned"
    done = run_hil("tune", capture, "--workers", "1", "-o", out, "--no-progress")
    done.one_line_error("tune", f"--objective armse needs the truth: none beside {capture}")
    assert not out.exists()
