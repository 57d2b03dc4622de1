"""Capture readers under hostile input: a gzipped capture of any format python-can reads is
bounded as the plain file is, and its truncation check compares what it unpacks to; a SQLite
capture's rows are checked; a bad byte in a text capture loses no frame before it."""

from __future__ import annotations

import contextlib
import gzip
import shutil
import sqlite3
import tracemalloc
from pathlib import Path

import can
import pytest
from can.io import blf
from helpers import run_hil

from hil.cli import main
from hil.errors import HilError
from hil.io import capture as capture_module
from hil.io.blf import MAX_BLF_OBJECT_BYTES
from hil.io.capture import read_blocks, read_capture
from hil.io.mf4 import load_asammdf


@pytest.fixture(scope="module")
def captures(tmp_path_factory) -> Path:
    """A minute of the seed scenario in every format python-can writes and reads, each also
    gzipped (``cap.blf.gz`` beside ``cap.blf``)."""
    folder = tmp_path_factory.mktemp("cap")
    assert main(["emulate", "-i", "virtual", "-d", "60", "-r", str(folder / "cap.log")]) == 0
    frames = list(can.LogReader(str(folder / "cap.log")))
    for suffix in (".blf", ".asc", ".trc", ".csv", ".mf4"):
        if suffix == ".mf4":
            load_asammdf()
        with can.Logger(str(folder / f"cap{suffix}")) as writer:
            for msg in frames:
                msg.channel = None
                writer.on_message_received(msg)
    for path in list(folder.glob("cap.*")):
        if path.suffix in (".log", ".blf", ".asc", ".trc", ".csv", ".mf4"):
            with path.open("rb") as f, gzip.open(f"{path}.gz", "wb") as g:
                shutil.copyfileobj(f, g)
    return folder


@pytest.mark.parametrize("suffix", [".log", ".blf", ".asc", ".trc", ".csv", ".mf4"])
def test_every_gzipped_format_gives_the_frames_of_its_plain_file(captures, suffix):
    """Before: a valid cap.blf.gz was refused as "truncated" (the gzipped size compared with
    the size the BLF header says was written)."""
    plain = [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in read_capture(captures / f"cap{suffix}")]
    packed = [
        (m.timestamp, m.arbitration_id, bytes(m.data)) for m in read_capture(captures / f"cap{suffix}.gz")
    ]
    assert len(plain) > 1000 and packed == plain


def test_a_cut_gzipped_blf_says_truncated_at_its_unpacked_size(captures, tmp_path):
    data = (captures / "cap.blf").read_bytes()
    cut = tmp_path / "cut.blf.gz"
    cut.write_bytes(gzip.compress(data[: len(data) // 2]))
    with pytest.raises(HilError) as exc:
        sum(1 for _ in read_capture(cut))
    assert str(exc.value).startswith(f"{cut}: truncated: {len(data) // 2} of the {len(data)} bytes written")


def _peak_bytes(read) -> int:
    tracemalloc.start()
    with contextlib.suppress(Exception):  # the bomb's own error
        read()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak


def test_a_gzipped_blf_container_of_256_mib_is_refused_within_bounded_memory(captures, tmp_path):
    """One uncompressed container claiming 256 MiB, gzipped to ~250 kB. Before: python-can's
    own reader took the .gz and read the container whole (a 1 GiB one: 2.3 GB)."""
    size = 256 * 2**20
    good = (captures / "cap.blf").read_bytes()
    header_size = blf.FILE_HEADER_STRUCT.unpack_from(good)[1]
    bomb = tmp_path / "bomb.blf.gz"
    with gzip.open(bomb, "wb", compresslevel=1) as g:
        g.write(good[:header_size])
        body = blf.OBJ_HEADER_BASE_STRUCT.size + blf.LOG_CONTAINER_STRUCT.size + size
        g.write(
            blf.OBJ_HEADER_BASE_STRUCT.pack(
                b"LOBJ", blf.OBJ_HEADER_BASE_STRUCT.size, 1, body, blf.LOG_CONTAINER
            )
        )
        g.write(blf.LOG_CONTAINER_STRUCT.pack(blf.NO_COMPRESSION, size))
        for _ in range(size // 2**20):
            g.write(bytes(2**20))
    with pytest.raises(
        HilError, match=f"{bomb}: damaged in 1 place, .*an object header claiming {body} bytes"
    ):
        sum(1 for _ in read_blocks(bomb))
    ours = _peak_bytes(lambda: sum(1 for _ in read_blocks(bomb)))
    theirs = _peak_bytes(lambda: sum(1 for _ in can.LogReader(str(bomb))))
    assert theirs > size  # the bomb is one: python-can's own reader holds all of it
    assert ours < 3 * MAX_BLF_OBJECT_BYTES, ours


def test_a_gzipped_mf4_is_unpacked_to_a_file_no_larger_than_its_bound(captures, tmp_path, monkeypatch):
    """python-can reads an .mf4.gz whole into memory; here it goes to a temporary file (asammdf
    maps a file), at most MAX_GUNZIPPED_MF4_BYTES of it."""
    monkeypatch.setattr(capture_module, "MAX_GUNZIPPED_MF4_BYTES", 1024)
    with pytest.raises(HilError, match=f"{captures / 'cap.mf4.gz'}: unpacks to more than 1024 bytes"):
        sum(1 for _ in read_capture(captures / "cap.mf4.gz"))


def test_a_gzipped_sqlite_capture_is_refused_in_one_line(tmp_path):
    bad = tmp_path / "x.db.gz"
    bad.write_bytes(gzip.compress(b"x"))
    with pytest.raises(HilError, match="a gzipped SQLite capture: unpack it first"):
        sum(1 for _ in read_capture(bad))


def _sqlite_capture(path: Path, *rows: tuple[object, ...]) -> Path:
    """A capture in python-can's SQLite layout, with these rows."""
    with contextlib.closing(sqlite3.connect(path)) as con:
        con.execute("CREATE TABLE messages (ts, arbitration_id, extended, remote, error, dlc, data)")
        con.executemany("INSERT INTO messages VALUES (?, ?, ?, ?, ?, ?, ?)", rows)
        con.commit()
    return path


GOOD_ROW = (1.0, 0x0A0, 0, 0, 0, 8, bytes(8))


@pytest.mark.parametrize(
    ("row", "said"),
    [
        (("abc", *GOOD_ROW[1:]), "row 2: ts = 'abc' is not a number"),
        ((None,) * 7, "row 2: ts = None is not a number"),
        ((1.0, "x", *GOOD_ROW[2:]), "row 2: arbitration_id = 'x' is not an integer"),
        ((*GOOD_ROW[:6], bytes(100_000)), "row 2: data is not a CAN frame's 0 to 64 bytes"),
    ],
)
def test_a_sqlite_capture_with_a_cell_of_the_wrong_type_is_one_line(tmp_path, row, said):
    """Before: python-can built a Message of whatever a row held, and a text timestamp was a
    traceback where the frames were used."""
    db = _sqlite_capture(tmp_path / "x.db", GOOD_ROW, row)
    run = run_hil("replay", db, "--rerun", "none", "-o", tmp_path / "out")
    assert said in run.one_line_error("replay", db)


def test_a_bad_byte_in_a_text_capture_loses_no_frame_before_it(captures, tmp_path):
    """Before: text was decoded 8 KiB at a time, so the frames decoded with the bad byte (up to
    8 KiB of them) were lost, and the error said a ValueError of no line."""
    lines = (captures / "cap.log").read_bytes().splitlines(keepends=True)
    bad = tmp_path / "bad.log"
    bad.write_bytes(b"".join(lines[:1000]) + b"(1.0) vcan0 0A0#\xff\xff\n" + b"".join(lines[1000:]))
    got = []
    with pytest.raises(HilError) as exc:
        got.extend(read_capture(bad))
    assert len(got) == 1000
    assert (
        str(exc.value)
        == f"{bad}, line 1001: unreadable after frame 1000 (not UTF-8 text (byte 0xff at column 17))"
    )
