"""Damaged text captures (.log, .csv, .asc, .trc): a line cut, junk among the frames, a frame's
data cut short: the damage named at its line, every frame before it used, exit status 2
(docs/reliability.md, files). python-can's .asc and .trc readers skip what they cannot read,
and every reader reads a frame whose hex is cut as a shorter one: none of that is silent."""

from __future__ import annotations

import json
from pathlib import Path

import can
import pytest
from helpers import emulate_to_capture, run_hil

from hil.config.scenario import with_overrides
from hil.io.capture import read_capture
from hil.io.textio import LineError, TextLines

TEXT_FORMATS = (".log", ".csv", ".asc", ".trc")


@pytest.fixture(scope="module")
def captures(seed, codec, tmp_path_factory) -> dict[str, Path]:
    """One 20 s run of the emulator, written by python-can's writer of each text format."""
    folder = tmp_path_factory.mktemp("text")
    sc = with_overrides(seed, simulation={"duration_s": 20.0})
    _, log, _ = emulate_to_capture(sc, codec, folder, "run")
    out = {".log": log}
    for suffix in TEXT_FORMATS[1:]:
        out[suffix] = folder / f"run{suffix}"
        with can.LogReader(log) as reader, can.Logger(out[suffix]) as writer:
            for msg in reader:
                writer.on_message_received(msg)
    return out


def frame_lines(path: Path) -> list[int]:
    """The indexes of a capture's lines that python-can reads a frame from (each line on its own
    after the header), for damage placed on one of them."""
    lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
    frame = ("#", " Rx ", " DT ")  # candump's, ASC's, TRC's; a CSV row has python-can's 7 columns
    return [i for i, x in enumerate(lines) if i > 20 and (any(f in x for f in frame) or x.count(",") == 6)]


def damaged(src: Path, dst: Path, at: int, line: str | None, cut: bool = False) -> tuple[Path, int]:
    """``src`` with its line ``at`` (0-based) replaced by ``line`` (None: ``src``'s own cut in
    half, and the file ends there); with how many frames python-can reads from the lines
    before it (a file of those alone)."""
    lines = src.read_text(encoding="utf-8").splitlines(keepends=True)
    before = dst.with_name("before-" + dst.name)
    before.write_text("".join(lines[:at]), encoding="utf-8")
    with can.LogReader(before) as reader:
        frames_before = sum(1 for _ in reader)
    new = lines[at][: len(lines[at]) // 2] if line is None else line
    dst.write_text("".join(lines[:at]) + new + ("" if cut else "".join(lines[at + 1 :])), encoding="utf-8")
    return dst, frames_before


def replay_refuses(capture: Path, line: int, frames: int, said: str, tmp_path: Path) -> None:
    """``hil replay`` of a damaged capture: exit 2, one line naming the capture, the damaged
    line and the frames before it, nothing else on stderr; those frames replayed."""
    out = tmp_path / "out"
    run = run_hil("replay", capture, "-o", out, "--rerun", "none")
    errors = [x for x in run.err.splitlines() if not x.startswith("hil replay: clock:")]
    assert run.rc == 2 and len(errors) == 1, run
    assert errors[0].startswith(
        f"hil replay: error: {capture}, line {line}: unreadable after frame {frames} ("
    )
    assert said in errors[0], errors[0]
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["frames"] == frames and summary["error"] == errors[0].removeprefix("hil replay: error: ")


@pytest.mark.parametrize("suffix", TEXT_FORMATS)
def test_a_capture_cut_inside_a_line_names_that_line(captures, suffix, tmp_path):
    src = captures[suffix]
    at = frame_lines(src)[len(frame_lines(src)) // 2]
    capture, frames = damaged(src, tmp_path / f"cut{suffix}", at, None, cut=True)
    replay_refuses(capture, at + 1, frames, "cut: the file ends inside this line", tmp_path)


@pytest.mark.parametrize("suffix", TEXT_FORMATS)
def test_a_junk_line_among_the_frames_is_named_not_skipped(captures, suffix, tmp_path):
    src = captures[suffix]
    at = frame_lines(src)[len(frame_lines(src)) // 2]
    capture, frames = damaged(src, tmp_path / f"junk{suffix}", at, "hello, this is no frame\n")
    said = {".log": "ValueError", ".csv": "ValueError", ".asc": "not a line of an ASC capture"}
    replay_refuses(capture, at + 1, frames, said.get(suffix, "not a line of a TRC capture"), tmp_path)


def test_a_log_frame_cut_inside_its_hex_is_refused_not_read_short(captures, tmp_path):
    src = captures[".log"]
    at = frame_lines(src)[100]
    head = src.read_text(encoding="utf-8").splitlines()[at].split("#")[0]
    capture, frames = damaged(src, tmp_path / "odd.log", at, head + "#A2007 R\n")
    replay_refuses(capture, at + 1, frames, "a frame of DLC 2 with 3 data bytes", tmp_path)


def test_an_asc_frame_with_fewer_bytes_than_its_dlc_is_refused(captures, tmp_path):
    src = captures[".asc"]
    at = frame_lines(src)[100]
    line = src.read_text(encoding="utf-8").splitlines()[at]
    capture, frames = damaged(src, tmp_path / "short.asc", at, line.rsplit(" ", 6)[0] + "\n")
    replay_refuses(capture, at + 1, frames, "a frame of DLC 8 with 2 data bytes", tmp_path)


def test_a_trc_line_its_reader_cannot_parse_is_named_and_not_logged(captures, tmp_path):
    """python-can's TRCReader logs such a line (a warning on stderr) and goes on."""
    src = captures[".trc"]
    at = frame_lines(src)[100]
    number = src.read_text(encoding="utf-8").splitlines()[at].split()[0]
    capture, frames = damaged(src, tmp_path / "short.trc", at, f"{number}  1234.000 DT\n")
    replay_refuses(capture, at + 1, frames, "python-can's reader cannot parse this line", tmp_path)


@pytest.mark.parametrize("suffix", TEXT_FORMATS)
def test_every_frame_of_an_undamaged_capture_is_read(captures, suffix):
    """The checks refuse nothing python-can's writers write."""
    with can.LogReader(captures[".log"]) as reader:
        expected = [(m.arbitration_id, bytes(m.data)) for m in reader]
    assert [(m.arbitration_id, bytes(m.data)) for m in read_capture(captures[suffix])] == expected


def test_text_lines_without_the_capture_checks_keep_a_last_line_without_its_newline(tmp_path):
    """Truth files and tables (hand-edited, often without the last newline) are read whole."""
    path = tmp_path / "t.csv"
    path.write_bytes(b"a,b\n1,2")
    with open(path, "rb") as f:
        assert list(TextLines(f)) == ["a,b\n", "1,2"]
    with open(path, "rb") as f, pytest.raises(LineError, match="cut"):
        list(TextLines(f, whole_lines=True))
