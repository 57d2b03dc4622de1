"""Every input read through one bounded reader (hil.io.textio): by what is read, not by what
``stat`` says; a FIFO or a device refused in one line before anything is read (unless
``hil replay --stream`` asks for a stream); a line that cannot be text said at its own line,
with every line before it delivered. Most checks are real ``hil`` processes, bounded in
memory and time (helpers.run_hil), so an unbounded read or a blocked open fails the test."""

from __future__ import annotations

import contextlib
import gzip
import io
import os
import re
import threading
import time
from pathlib import Path

import pytest
from helpers import REPO, run_hil

from hil.errors import HilError
from hil.io import textio

SEED_FILTER = REPO / "filters" / "seed.toml"
HEADER = "t_s,gyro_x_rad_s,gyro_y_rad_s,gyro_z_rad_s,mag_x_ut,mag_y_ut,mag_z_ut,temp_degc"


@pytest.fixture
def fifo(tmp_path: Path) -> Path:
    """A FIFO no one writes: opening it for reading the usual way blocks forever."""
    path = tmp_path / "fifo.toml"
    os.mkfifo(path)
    return path


def _filter_naming(tmp_path: Path, scenario: Path) -> Path:
    """The seed filter with its [model] scenario = ``scenario``."""
    text = SEED_FILTER.read_text().replace('scenario = "../scenarios/seed.toml"', f'scenario = "{scenario}"')
    assert str(scenario) in text
    path = tmp_path / "naming.toml"
    path.write_text(text)
    return path


# Where a file is given (the command, its arguments around the path) and what it is called.
SOMEWHERE = {
    "scenario": (("emulate", "-i", "virtual", "-d", "5", "-s"), ()),
    "filter": (("replay", "x.log", "-f"), ()),
    "truth": (("replay", "x.log", "-t"), ()),  # read before the capture is
    "samples": (("convert",), ("-o", "out.log")),
}


@pytest.mark.parametrize("where", SOMEWHERE)
@pytest.mark.parametrize("device", ["fifo", "/dev/zero"])
def test_a_fifo_or_a_device_is_refused_in_one_line_before_it_is_read(tmp_path, fifo, where, device):
    """Before: a FIFO blocked every one of these forever; /dev/zero as a scenario or filter
    file was read until memory ran out (7.5 GB), as a truth file or a table it said "line 1:
    longer than 4096 characters"."""
    path = fifo if device == "fifo" else Path(device)
    before, after = SOMEWHERE[where]
    (tmp_path / "x.log").write_text("(0.000000) vcan0 123#00\n")
    run = run_hil(*before, path, *after, cwd=tmp_path, timeout_s=60)
    line = run.one_line_error(before[0], path)
    assert "not a regular file" in line


@pytest.mark.parametrize("device", ["fifo", "/dev/zero"])
def test_a_filter_files_model_scenario_that_is_a_fifo_or_a_device_is_refused_naming_both(
    tmp_path, fifo, device
):
    path = fifo if device == "fifo" else Path(device)
    naming = _filter_naming(tmp_path, path)
    run = run_hil("replay", "x.log", "-f", naming, cwd=tmp_path, timeout_s=60)
    line = run.one_line_error("replay", naming)
    assert f"model.scenario: {path}: " in line and "not a regular file" in line


def test_a_capture_that_is_a_fifo_is_refused_without_stream(tmp_path):
    capture = tmp_path / "pipe.log"
    os.mkfifo(capture)
    run = run_hil("replay", capture, "--rerun", "none", cwd=tmp_path, timeout_s=60)
    assert "hil replay --stream reads one from a stream" in run.one_line_error("replay", capture)


def test_a_capture_from_a_fifo_is_replayed_with_stream(tmp_path):
    """``--stream``: a capture from a pipe, read once as it comes (gzipped too)."""
    source = tmp_path / "src.log"
    assert run_hil("emulate", "-i", "virtual", "-d", "30", "-r", source).rc == 0
    # the writer after the reader (which waits for it), then the writer first
    for name, data, delay_s in (
        ("pipe.log", source.read_bytes(), 15.0),
        ("pipe.log.gz", gzip.compress(source.read_bytes()), 0.0),
    ):
        capture = tmp_path / name
        os.mkfifo(capture)
        writer = threading.Thread(target=_write_quietly, args=(capture, data, delay_s), daemon=True)
        writer.start()
        run = run_hil(
            "replay", capture, "--stream", "--rerun", "none", "-o", tmp_path / f"{name}.out", timeout_s=300
        )
        os.close(os.open(capture, os.O_RDONLY | os.O_NONBLOCK))  # a writer still waiting goes on, and ends
        writer.join(timeout=10)
        assert run.rc == 0, run
        assert f"replayed {source.read_text().count(chr(10))} frames of {capture}" in run.out


def _write_quietly(fifo: Path, data: bytes, delay_s: float) -> None:
    time.sleep(delay_s)
    with contextlib.suppress(BrokenPipeError):  # the reader failed: the test says so
        fifo.write_bytes(data)


def test_a_bad_byte_is_said_at_its_own_line_and_every_line_before_it_is_delivered():
    """Before: text was decoded 8 KiB at a time, so a bad byte lost the good lines decoded
    with it and was reported at the wrong line as "longer than 4096 characters"."""
    good = [f"line {i}\n" for i in range(1, 1001)]
    data = "".join(good).encode() + b"bad \xff byte\n" + b"after\n"
    lines = textio.TextLines(io.BytesIO(data))
    got = []
    with pytest.raises(textio.LineError) as exc:
        got.extend(lines)
    assert got == good
    assert exc.value.line == 1001 and exc.value.problem == "not UTF-8 text (byte 0xff at column 5)"


def test_a_line_longer_than_the_bound_is_refused_and_one_at_the_bound_read():
    at = b"x" * textio.MAX_LINE_BYTES
    assert list(textio.TextLines(io.BytesIO(at + b"\n" + at))) == [at.decode() + "\n", at.decode()]
    with pytest.raises(textio.LineError, match=f"longer than {textio.MAX_LINE_BYTES} bytes"):
        list(textio.TextLines(io.BytesIO(b"ok\n" + at + b"x\n")))


def test_crlf_lines_and_a_byte_order_mark_read_as_plain_lines():
    assert list(textio.TextLines(io.BytesIO(b"\xef\xbb\xbfa,b\r\n1,2\r\n"))) == ["a,b\n", "1,2\n"]


def test_bounded_lines_name_the_file_and_the_line(tmp_path):
    path = tmp_path / "t.csv"
    path.write_bytes(b"a\nb\n\xc3\n")
    with textio.open_input(path, "table") as f, pytest.raises(HilError) as exc:
        list(textio.bounded_lines(f, path))
    assert str(exc.value) == f"{path}, line 3: not UTF-8 text (byte 0xc3 at column 1)"


def test_a_missing_file_a_folder_and_a_nul_in_a_name_are_one_line_each(tmp_path):
    for path, said in (
        (tmp_path / "none.toml", "cannot read the scenario file (No such file or directory)"),
        (tmp_path, "a folder, not a scenario file"),
        ("a\0b", "a NUL character in its name"),
    ):
        with pytest.raises(HilError, match=re.escape(said)):
            textio.open_input(path, "scenario file")
