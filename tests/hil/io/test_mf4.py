"""MF4 captures (python-can's mf4 extra, asammdf): recorded, converted and replayed like the
others, frame for frame; a cut, empty or foreign one is one line; a killed recording is lost."""

import gc
import subprocess
import sys
import time

import can
import numpy as np
import pytest
from helpers import start_emulate

from estimator.rows import read_estimates
from hil.cli import main
from hil.io.bus import SafeWriter
from hil.io.capture import read_capture


def fields(msg):
    """What a capture must keep of a frame (the timestamp compared apart, to 1 µs)."""
    return (
        msg.arbitration_id,
        msg.is_extended_id,
        msg.is_remote_frame,
        msg.is_error_frame,
        msg.is_rx,
        msg.dlc,
        bytes(msg.data),
    )


def assert_same_frames(got, want):
    assert [fields(m) for m in got] == [fields(m) for m in want]
    stamps = np.array([m.timestamp for m in got]) - np.array([m.timestamp for m in want])
    assert np.abs(stamps).max() < 1e-6


def write(path, messages):
    with SafeWriter(path) as writer:
        for msg in messages:
            writer.on_message_received(msg)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One minute of the seed scenario as candump .log, and its frames written to .mf4."""
    folder = tmp_path_factory.mktemp("mf4")
    assert main(["emulate", "-i", "virtual", "-d", "60", "-r", str(folder / "run.log")]) == 0
    write(folder / "run.mf4", read_capture(folder / "run.log"))
    return folder


def test_frames_written_to_mf4_read_back_identical_flags_and_all(run, tmp_path):
    frames = list(read_capture(run / "run.log"))
    t = frames[-1].timestamp
    odd = [  # what an ICD run never sends, but a bus may carry
        can.Message(timestamp=t + 0.1, arbitration_id=0x1ABCDEF0, is_extended_id=True, data=b"\x01\x02\x03"),
        can.Message(
            timestamp=t + 0.2, arbitration_id=0x123, is_extended_id=False, is_remote_frame=True, dlc=4
        ),
        can.Message(
            timestamp=t + 0.3, arbitration_id=0x0A0, is_extended_id=False, data=bytes(8), is_rx=False
        ),
        can.Message(
            timestamp=t + 0.4, is_error_frame=True, arbitration_id=0x4, is_extended_id=False, data=bytes(8)
        ),
    ]
    write(tmp_path / "all.mf4", frames + odd)
    assert_same_frames(list(read_capture(tmp_path / "all.mf4")), frames + odd)
    assert_same_frames(list(read_capture(run / "run.mf4")), frames)


def test_replaying_the_mf4_gives_the_log_s_estimates(run, capsys):
    for name in ("run.log", "run.mf4"):
        assert main(["replay", str(run / name), "--rerun", "none", "-o", str(run / f"{name}.replay")]) == 0
    log, mf4 = (read_estimates(run / f"{name}.replay" / "estimates.csv") for name in ("run.log", "run.mf4"))
    assert len(log["t_s"]) > 1000 and log.keys() == mf4.keys()
    for column in log:
        np.testing.assert_array_equal(mf4[column], log[column], err_msg=column)


def test_emulate_records_and_convert_writes_mf4(tmp_path):
    assert main(["emulate", "-i", "virtual", "-d", "10", "-r", str(tmp_path / "rec.mf4")]) == 0
    recorded = list(read_capture(tmp_path / "rec.mf4"))
    assert len(recorded) > 200 and (tmp_path / "rec.mf4.truth.csv").is_file()
    lines = [
        "t_s,gyro_x_rad_s,gyro_y_rad_s,gyro_z_rad_s,mag_x_ut,mag_y_ut,mag_z_ut,temp_gyro_degc,temp_mag_degc"
    ]
    lines += [
        f"{0.1 * i:.1f},0.01,0.02,{i / 100},,,,21.5," if i % 2 else f"{0.1 * i:.1f},,,,20,-5,{i},,19.0"
        for i in range(40)
    ]
    (tmp_path / "lab.csv").write_text("\n".join(lines) + "\n")
    for suffix in (".log", ".mf4"):
        assert main(["convert", str(tmp_path / "lab.csv"), "-o", str(tmp_path / f"lab{suffix}")]) == 0
    assert_same_frames(list(read_capture(tmp_path / "lab.mf4")), list(read_capture(tmp_path / "lab.log")))


@pytest.mark.parametrize("kind", ["empty", "cut", "foreign"])
def test_an_empty_cut_or_foreign_mf4_is_one_line(run, tmp_path, capsys, kind):
    bad = tmp_path / f"{kind}.mf4"
    whole = (run / "run.mf4").read_bytes()
    bad.write_bytes(
        {"empty": b"", "cut": whole[: len(whole) // 2], "foreign": (run / "run.log").read_bytes()}[kind]
    )
    assert main(["replay", str(bad), "--rerun", "none", "-o", str(tmp_path / "r")]) == 2
    gc.collect()  # asammdf's half-made objects go here: nothing of theirs may reach stderr
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"hil replay: error: {bad}: "), err


def test_a_killed_mf4_recording_is_lost_and_replay_says_so(tmp_path, capsys):
    """MF4 is written when its writer stops: a SIGKILL leaves an empty file (the docs say so)."""
    rec = tmp_path / "killed.mf4"
    proc = start_emulate(rec, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    truth = tmp_path / "killed.mf4.truth.csv"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not truth.exists() or truth.stat().st_size < 2000):
        time.sleep(0.05)  # the truth's first flush: the emulator is sending
    time.sleep(2.0)
    proc.kill()
    proc.wait(10)
    assert rec.stat().st_size == 0
    assert main(["replay", str(rec), "--rerun", "none", "-o", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        f"hil replay: error: {rec}: empty (an MF4 capture is written when its recording stops; "
        "a killed one is lost)"
    )


def test_python_can_imports_without_asammdf_until_an_mf4_is_used(tmp_path):
    """hil/io/mf4.py: asammdf (about 1 s, with pandas) is loaded for MF4 files only."""
    code = (
        "import sys, hil.io.bus as b, can; print('asammdf' in sys.modules and sys.modules['asammdf'] is not None); "
        f"w = b.SafeWriter({str(tmp_path / 'x.mf4')!r}); w.stop(); "
        "print(sys.modules['asammdf'] is not None)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "True"], out.stderr


def _blocks(data: bytes, block_id: bytes) -> list[int]:
    """The offsets of the blocks with this id (found by their id's bytes: enough for our own files)."""
    at, out = data.find(block_id), []
    while at >= 0:
        out.append(at)
        at = data.find(block_id, at + 1)
    return out


@pytest.mark.parametrize("block_id", [b"##CN", b"##CG", b"##DG"])
def test_an_mf4_whose_chain_loops_back_is_one_line_not_a_hang(run, tmp_path, capsys, block_id):
    """asammdf follows a chain of channels, groups or data groups without remembering where
    it has been, and never returns on one that loops (as fuzzed files do): here the last
    block of a chain is linked back to its first, and the replay refuses the file at once."""
    data = bytearray((run / "run.mf4").read_bytes())
    first, last = _blocks(data, block_id)[0], _blocks(data, block_id)[-1]
    data[last + 24 : last + 32] = first.to_bytes(8, "little")  # its link to the next block
    (tmp_path / "loop.mf4").write_bytes(data)
    start = time.monotonic()
    assert main(["replay", str(tmp_path / "loop.mf4"), "--rerun", "none", "-o", str(tmp_path / "o")]) == 2
    assert time.monotonic() - start < 10
    assert capsys.readouterr().err.strip() == (
        f"hil replay: error: {tmp_path / 'loop.mf4'}: the MF4 block chains loop back to offset {first}"
    )


def test_an_mf4_link_outside_the_file_or_a_block_longer_than_it_is_one_line(run, tmp_path, capsys):
    data = (run / "run.mf4").read_bytes()
    cn = _blocks(data, b"##CN")[0]
    outside = bytearray(data)
    outside[cn + 24 : cn + 32] = (len(data) + 8).to_bytes(8, "little")
    too_long = bytearray(data)
    too_long[cn + 8 : cn + 16] = len(data).to_bytes(8, "little")
    for name, bad, said in [
        ("outside", outside, f"an MF4 link points outside the file (offset {len(data) + 8})"),
        ("long", too_long, f"the MF4 block at offset {cn} does not fit its length"),
    ]:
        (tmp_path / f"{name}.mf4").write_bytes(bad)
        assert (
            main(["replay", str(tmp_path / f"{name}.mf4"), "--rerun", "none", "-o", str(tmp_path / name)])
            == 2
        )
        assert capsys.readouterr().err.strip() == f"hil replay: error: {tmp_path / f'{name}.mf4'}: {said}"
