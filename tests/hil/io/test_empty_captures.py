"""A capture that ends before its first frame (a recording killed before it wrote one, a
writer stopped at once, an empty file) is one line saying so and exit status 2, wherever
captures are read, not "replayed 0 frames"."""

import pytest

from hil.cli import main
from hil.errors import HilError
from hil.io.bus import SafeWriter
from hil.io.capture import read_blocks, read_capture

FORMATS = [".log", ".asc", ".csv", ".trc", ".blf", ".db", ".mf4"]


def _written_empty(tmp_path, suffix):
    """What python-can's writer for ``suffix`` leaves with no frame: a header (BLF's 144
    bytes, the CSV's line, ASC's lines), an SQLite table with no rows, or nothing at all."""
    path = tmp_path / f"none{suffix}"
    SafeWriter(path).stop()
    return path


def _zero_bytes(tmp_path, suffix):
    path = tmp_path / f"zero{suffix}"
    path.write_bytes(b"")
    return path


@pytest.mark.parametrize("suffix", FORMATS)
@pytest.mark.parametrize("make", [_written_empty, _zero_bytes])
def test_a_capture_without_frames_is_an_error_of_the_capture_reader(tmp_path, suffix, make):
    path = make(tmp_path, suffix)
    for read in (read_capture, read_blocks):
        with pytest.raises(HilError) as raised:
            list(read(path))
        if suffix == ".mf4" and make is _zero_bytes:  # its own line: a killed MF4 recording is lost
            assert str(raised.value).startswith(f"{path}: empty (an MF4 capture is written when")
        else:
            assert str(raised.value) == f"{path}: no frames: the capture ends before its first frame"


@pytest.mark.parametrize("suffix", [".blf", ".log", ".db"])
def test_replaying_a_capture_without_frames_says_so_in_one_line_and_exits_2(tmp_path, capsys, suffix):
    path = _written_empty(tmp_path, suffix)
    rc = main(["replay", str(path), "--rerun", "none", "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert err == [f"hil replay: error: {path}: no frames: the capture ends before its first frame"]
