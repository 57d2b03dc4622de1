"""Files under faults: a cut or corrupt capture is one line naming the file and where, with
the readable part used; a recording cut by SIGKILL is readable up to its last second; a
full disk is one line; input files are bounded in size; every writer, recorder and bus
wrapper closes its file or bus on leaving its ``with`` block, also when the block raises."""

import contextlib
import subprocess
import time
import tracemalloc
import zlib

import can
import numpy as np
import pytest
from can.io import blf
from helpers import run_hil, start_emulate

from estimator.node import CsvSink
from estimator.rerun_log import RerunLog
from estimator.rows import ROW, ROW_FIELDS, read_estimates
from hil.cli import main
from hil.config.scenario import load_scenario
from hil.config.schema import MAX_TOML_BYTES
from hil.errors import ScenarioError
from hil.io.blf import MAX_BLF_OBJECT_BYTES
from hil.io.bus import Recorder, ReopeningBus, SafeWriter, resolve_bus_config
from hil.io.capture import read_blocks
from hil.io.textio import MAX_LINE_BYTES
from hil.io.truth_file import TRUTH_COLUMNS, TruthWriter, read_truth, truth_metadata


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """Two minutes of the seed scenario as .log and .blf."""
    folder = tmp_path_factory.mktemp("cap")
    assert main(["emulate", "-i", "virtual", "-d", "120", "-r", str(folder / "cap.log")]) == 0
    with can.LogReader(str(folder / "cap.log")) as r, can.Logger(str(folder / "cap.blf")) as w:
        for m in r:
            m.channel = None
            w.on_message_received(m)
    return folder


def replay(path, out, capsys):
    rc = main(["replay", str(path), "--rerun", "none", "-o", str(out)])
    return rc, capsys.readouterr().err.strip(), read_estimates(out / "estimates.csv")["t_s"]


def test_a_truncated_blf_is_one_line_and_its_first_part_is_still_replayed(capture, tmp_path, capsys):
    data = (capture / "cap.blf").read_bytes()
    cut = tmp_path / "cut.blf"
    cut.write_bytes(data[: len(data) // 2])
    rc, err, t = replay(cut, tmp_path / "out", capsys)
    assert rc == 2 and len(err.splitlines()) == 1
    assert err.startswith(f"hil replay: error: {cut}: truncated: {len(data) // 2} of the {len(data)} bytes")
    assert 20 < t[-1] < 100  # the frames before the cut


def test_a_corrupt_line_in_a_candump_log_is_named_and_the_frames_before_it_are_used(
    capture, tmp_path, capsys
):
    lines = (capture / "cap.log").read_text().splitlines()
    lines.insert(1500, "(1797320000.000000) vcan0 0A0#ZZ")
    bad = tmp_path / "bad.log"
    bad.write_text("\n".join(lines) + "\n")
    rc, err, t = replay(bad, tmp_path / "out", capsys)
    assert rc == 2 and len(err.splitlines()) == 1
    assert err.startswith(f"hil replay: error: {bad}, line 1501: unreadable after frame 1500 (ValueError")
    assert len(t) > 1200  # ~1,500 frames, a minute of mission time, before it


def test_a_recording_cut_by_sigkill_is_readable_up_to_its_last_second(tmp_path):
    """SIGKILL leaves no chance to close files: what was flushed (at least every second) is there."""
    rec = tmp_path / "killed.log"
    proc = start_emulate(
        rec,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    truth = tmp_path / "killed.log.truth.csv"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not rec.exists() or rec.stat().st_size < 2000):
        time.sleep(0.05)  # the first flush: the emulator has started
    time.sleep(4.0)
    proc.kill()
    proc.wait(10)
    frames = []
    try:
        for m in can.LogReader(str(rec)):
            frames.append(m)
    except ValueError:  # a last line cut half-way
        pass
    span = frames[-1].timestamp - frames[0].timestamp
    assert span > 3.0  # ≥ 4 s ran, at most the last second unflushed
    rows = truth.read_text().splitlines()
    assert len(rows) > 30  # the truth, flushed the same way (10 Hz)


def test_a_full_disk_is_one_line_not_a_traceback(tmp_path):
    """A write the file system refuses, as on a full disk: here a file-size limit, since an
    output is never written through a link (such as one to /dev/full)."""
    done = run_hil("emulate", "-i", "virtual", "-d", "30", "-r", tmp_path / "full.log", max_file_bytes=20_000)
    err = done.err.strip()
    assert done.rc == 2 and len(err.splitlines()) == 1 and "File too large" in err, err


def test_a_scenario_file_bigger_than_any_real_one_is_refused_before_it_is_read(tmp_path):
    big = tmp_path / "big.toml"
    big.write_text("# " + "x" * MAX_TOML_BYTES + "\n")
    with pytest.raises(
        ScenarioError, match=r"big.toml: more than \d+ bytes: larger than a scenario or filter file can be"
    ):
        load_scenario(big)


def test_a_capture_line_longer_than_any_frame_is_refused_without_reading_it_whole(capture, tmp_path, capsys):
    lines = (capture / "cap.log").read_text().splitlines()
    lines.insert(100, "(1797320000.000000) vcan0 0A0#" + "00" * 5_000_000)  # 10 MB on one line
    hostile = tmp_path / "hostile.log"
    hostile.write_text("\n".join(lines) + "\n")
    rc, err, _ = replay(hostile, tmp_path / "out", capsys)
    assert rc == 2 and len(err.splitlines()) == 1
    assert (
        err == f"hil replay: error: {hostile}, line 101: unreadable after frame 100 (longer than 4096 bytes)"
    )


def _blf_container(packed: bytes, unpacked_size: int) -> bytes:
    """One BLF LOG_CONTAINER object, zlib-packed (the layout python-can writes)."""
    body = blf.LOG_CONTAINER_STRUCT.pack(blf.ZLIB_DEFLATE, unpacked_size) + packed
    size = blf.OBJ_HEADER_BASE_STRUCT.size + len(body)
    header = blf.OBJ_HEADER_BASE_STRUCT.pack(
        b"LOBJ", blf.OBJ_HEADER_BASE_STRUCT.size, 1, size, blf.LOG_CONTAINER
    )
    return header + body + b"\0" * (size % 4)


def _peak_bytes(read) -> int:
    tracemalloc.start()
    with contextlib.suppress(Exception):  # the bomb's own error
        read()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak


def test_a_blf_zlib_bomb_is_refused_within_bounded_memory(capture, tmp_path, capsys):
    """A container of 256 MiB of zeros packs to ~250 kB. python-can unpacks it whole; the
    replay stops at it with one line, having held at most a few times MAX_BLF_OBJECT_BYTES,
    and the frames before it are used."""
    zeros = 256 * 2**20
    z = zlib.compressobj(9)
    packed = b"".join(z.compress(bytes(2**20)) for _ in range(zeros // 2**20)) + z.flush()
    bomb = tmp_path / "bomb.blf"
    good = (capture / "cap.blf").read_bytes()
    bomb.write_bytes(good + _blf_container(packed, zeros))
    at = len(good)

    rc, err, t = replay(bomb, tmp_path / "out", capsys)
    assert rc == 2 and len(err.splitlines()) == 1
    assert f"{bomb}: unreadable after frame " in err
    assert f"the container at byte {at} unpacks to more than {MAX_BLF_OBJECT_BYTES} bytes" in err
    assert t[-1] > 110  # the whole two minutes before it

    ours = _peak_bytes(lambda: sum(1 for _ in read_blocks(bomb)))
    theirs = _peak_bytes(lambda: sum(1 for _ in can.BLFReader(str(bomb))))
    assert theirs > zeros  # the bomb is one: python-can's own reader holds all of it
    print(f"peak: ours {ours / 2**20:.1f} MiB, python-can's {theirs / 2**20:.1f} MiB")
    assert ours < 3 * MAX_BLF_OBJECT_BYTES, ours


def test_a_blf_object_of_an_impossible_size_is_refused_before_it_is_read(capture, tmp_path, capsys):
    """An object header claiming less than its own size would make python-can read the rest
    of the file at once; one claiming gigabytes would read that much."""
    good = (capture / "cap.blf").read_bytes()
    for name, size in (("small", 4), ("huge", 2**32 - 1)):
        bad = tmp_path / f"{name}.blf"
        bad.write_bytes(good + blf.OBJ_HEADER_BASE_STRUCT.pack(b"LOBJ", 16, 1, size, blf.LOG_CONTAINER))
        rc, err, t = replay(bad, tmp_path / name, capsys)
        assert rc == 2 and len(err.splitlines()) == 1
        assert err.startswith(f"hil replay: error: {bad}: damaged in 1 place, the first at byte {len(good)} ")
        assert f"(an object header claiming {size} bytes); no frame lost" in err
        assert t[-1] > 110


@pytest.mark.parametrize("kind", ["truth", "samples"])
def test_a_truth_or_sample_table_with_an_endless_line_is_refused_naming_the_line(
    capture, tmp_path, capsys, kind
):
    """``--truth`` files (replay, tune) and ``hil convert``'s tables are streamed line by line,
    none longer than MAX_LINE_BYTES, so one endless line is an error, not a memory fill."""
    if kind == "truth":
        lines = (capture / "cap.log.truth.csv").read_text().splitlines()
    else:
        header = "t_s,gyro_x_rad_s,gyro_y_rad_s,gyro_z_rad_s,mag_x_ut,mag_y_ut,mag_z_ut,temp_degc"
        lines = [header] + [f"{0.05 * i:.2f},0.01,0.02,0.03,20.0,-5.0,30.0,21.0" for i in range(1, 200)]
    lines.insert(50, "1," * 5_000_000)  # 10 MB on line 51
    hostile = tmp_path / f"hostile.{kind}.csv"
    hostile.write_text("\n".join(lines) + "\n")
    if kind == "truth":
        args = [
            "replay",
            str(capture / "cap.log"),
            "--truth",
            str(hostile),
            "--rerun",
            "none",
            "-o",
            str(tmp_path / "o"),
        ]
    else:
        args = ["convert", str(hostile), "-o", str(tmp_path / "x.log")]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"hil {args[0]}: error: {hostile}, line 51: longer than {MAX_LINE_BYTES} bytes", err


def test_a_truth_file_streamed_keeps_every_complete_row_of_a_cut_one(capture, tmp_path):
    """A truth file cut mid-row by a crash: every row before the cut, as the whole file has them."""
    whole = read_truth(capture / "cap.log.truth.csv")
    text = (capture / "cap.log.truth.csv").read_text()
    cut = tmp_path / "cut.truth.csv"
    cut.write_text(text[: len(text) // 2 + 7])
    part = read_truth(cut)
    n = len(part["t_s"])
    assert 0.4 * len(whole["t_s"]) < n < 0.6 * len(whole["t_s"])
    for name, column in part.items():
        np.testing.assert_array_equal(column, whole[name][:n])


# ----------------------------------------------------------------------------- with blocks


class BodyRaised(Exception):
    pass


def frame(i: int) -> can.Message:
    return can.Message(
        timestamp=1797320000.0 + i, arbitration_id=0x0A0, is_extended_id=False, data=bytes([i] * 8)
    )


def test_a_safe_writer_left_by_an_error_has_closed_its_capture_with_every_frame_in_it(tmp_path):
    path = tmp_path / "w.log"
    with pytest.raises(BodyRaised), SafeWriter(path) as writer:
        for i in range(3):
            writer.on_message_received(frame(i))
        raise BodyRaised
    assert writer.file.closed
    assert [m.data[0] for m in can.LogReader(str(path))] == [0, 1, 2]
    writer.stop()  # a second close does nothing


def test_a_recorder_left_by_an_error_has_written_the_frames_in_flight_and_shut_its_bus(tmp_path):
    config = resolve_bus_config("virtual", f"rec-{time.monotonic_ns()}")
    path = tmp_path / "r.log"
    with can.Bus(**config) as sender:
        with pytest.raises(BodyRaised), Recorder(config, path) as recorder:
            sender.send(frame(7))  # not drained: closing takes it
            raise BodyRaised
        assert recorder.writer.file.closed
        with pytest.raises(can.CanOperationError):
            recorder.bus.recv(0.0)
    assert [m.data[0] for m in can.LogReader(str(path))] == [7]
    recorder.close()  # a second close does nothing


def test_a_reopening_bus_left_by_an_error_has_stopped_its_thread_and_shut_its_bus(tmp_path):
    config = resolve_bus_config("virtual", f"live-{time.monotonic_ns()}")
    said: list[str] = []
    with pytest.raises(BodyRaised), ReopeningBus(config, [], say=said.append) as live:
        raise BodyRaised
    assert live.notifier.stopped
    with pytest.raises(can.CanOperationError):
        live.send(frame(0))
    assert said == []
    live.close()  # a second close does nothing


def test_a_truth_writer_left_by_an_error_has_flushed_and_closed_its_file(tmp_path, seed):
    path = tmp_path / "t.truth.csv"
    rows = np.arange(2 * len(TRUTH_COLUMNS), dtype=float).reshape(2, -1)
    rows[:, 1:5] = (1.0, 0.0, 0.0, 0.0)  # a truth's attitude is a unit quaternion
    with pytest.raises(BodyRaised), TruthWriter(path, truth_metadata(seed)) as writer:
        for row in rows:
            writer.write_row(row)  # within the flush interval: still buffered
        raise BodyRaised
    np.testing.assert_array_equal(read_truth(path)["t_s"], rows[:, 0])
    writer.close()


def test_a_csv_sink_left_by_an_error_has_flushed_and_closed_its_file(tmp_path):
    path = tmp_path / "estimates.csv"
    rows = np.zeros((3, len(ROW_FIELDS)))
    rows[:, ROW.t_s] = [0.1, 0.2, 0.3]
    with pytest.raises(BodyRaised), CsvSink(path) as sink:
        sink(rows)
        raise BodyRaised
    np.testing.assert_array_equal(read_estimates(path)["t_s"], rows[:, ROW.t_s])
    sink.close()


def test_a_rerun_log_left_by_an_error_has_sent_what_it_buffered_and_closed_its_file(tmp_path):
    # Written aside then renamed: with no earlier file to keep, what was written is kept.
    path, empty = tmp_path / "run.rrd", tmp_path / "empty.rrd"
    with RerunLog(f"save:{empty}"):
        pass  # the same recording without rows
    rows = np.zeros((3, len(ROW_FIELDS)))
    rows[:, ROW.t_s], rows[:, ROW.q0] = [0.1, 0.2, 0.3], 1.0  # three instants, unit quaternions
    with pytest.raises(BodyRaised), RerunLog(f"save:{path}") as log:
        log.rows(rows)  # under a batch: buffered, not sent
        raise BodyRaised
    assert path.stat().st_size > empty.stat().st_size  # the rows and the footer
    size_closed = path.stat().st_size
    log.close()  # a second close does nothing
    assert path.stat().st_size == size_closed
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".hil-")] == []
