"""Damage in a BLF file (one bit flipped in a container's zlib data or in an object's header)
loses the frames from the damage to the end of that container, not the rest of the file; it
is said in one line after every other frame was used."""

import re
import zlib

import can
import pytest
from can.io import blf

from hil.cli import main
from hil.errors import HilError
from hil.io.capture import read_capture

BASE = blf.OBJ_HEADER_BASE_STRUCT
CONTAINER_HEAD = BASE.size + blf.LOG_CONTAINER_STRUCT.size  # then the packed data


def key(m: can.Message) -> tuple[float, int, bytes]:
    return m.timestamp, m.arbitration_id, bytes(m.data)


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """Ten minutes of the seed scenario, written by python-can's own BLF writer (128 KiB
    containers, as loggers write them), with its frames and its containers' places."""
    folder = tmp_path_factory.mktemp("blf")
    assert main(["emulate", "-i", "virtual", "-d", "600", "-r", str(folder / "cap.log")]) == 0
    with can.LogReader(str(folder / "cap.log")) as r, can.Logger(str(folder / "cap.blf")) as w:
        for m in r:
            m.channel = None
            w.on_message_received(m)
    data = (folder / "cap.blf").read_bytes()
    containers = []  # (byte, object size)
    at = blf.FILE_HEADER_SIZE
    while at < len(data):
        size = BASE.unpack_from(data, at)[3]
        containers.append((at, size))
        at += size + size % 4
    assert len(containers) >= 5
    return folder / "cap.blf", [key(m) for m in read_capture(folder / "cap.blf")], containers


def _split(frames, c: int):
    """The frames of container ``c`` (python-can's writer fills each with 128 KiB of 48-byte
    objects, in order), the two that straddle its ends, and all the others."""
    size = blf.BLFWriter.max_container_size
    first = -(-c * size // 48)  # the first object wholly inside it
    last = ((c + 1) * size - 48) // 48
    return (
        frames[first : last + 1],
        {frames[first - 1], frames[last + 1]},
        frames[: first - 1] + frames[last + 2 :],
    )


def _read(path):
    """Every frame read, and the one-line error at the end (None without one)."""
    frames, error = [], None
    try:
        for m in read_capture(path):
            frames.append(key(m))
    except HilError as exc:
        error = str(exc)
    return frames, error


def _flip_until(data: bytes, at: int, size: int, wanted) -> tuple[int, str]:
    """The first bit from the middle of a container's packed data on whose flip zlib's
    error satisfies ``wanted``: the byte, and the error."""
    for i in range(at + (CONTAINER_HEAD + size) // 2, at + size):
        for bit in range(8):
            packed = bytearray(data[at + CONTAINER_HEAD : at + size])
            packed[i - at - CONTAINER_HEAD] ^= 1 << bit
            try:
                zlib.decompress(bytes(packed))
            except zlib.error as exc:
                if wanted(str(exc)):
                    return i * 8 + bit, str(exc)
    raise AssertionError("no such bit")


@pytest.mark.parametrize(
    "kind", ["incorrect data check", "invalid"]
)  # what one flipped bit does to zlib data: almost always the check, now and then a code
def test_a_bit_flipped_in_a_blf_container_loses_that_container_from_the_damage_on(capture, tmp_path, kind):
    path, frames, containers = capture
    data = path.read_bytes()
    c = 1
    at, size = containers[c]
    bit, zlib_error = _flip_until(data, at, size, lambda e: kind in e)
    bad = bytearray(data)
    bad[bit // 8] ^= 1 << bit % 8
    flipped = tmp_path / "flipped.blf"
    flipped.write_bytes(bad)

    got, error = _read(flipped)
    damaged, ends, others = _split(frames, c)
    assert set(others) <= set(got), "a frame of another container was lost"
    outside, inside = set(others) | ends, set(damaged)
    kept = [f for f in got if f not in outside]
    altered = [f for f in kept if f not in inside]
    assert len(altered) <= 2  # the damage may reach a frame before it is seen (its CRC catches most)
    assert len(kept) - len(altered) >= 0.3 * len(damaged)  # those before the damage, half-way through
    lost = len(set(frames) - set(got))
    assert error is not None and error.startswith(
        f"{flipped}: damaged in 1 place, the first at byte {at} ({zlib_error}); about "
    ), error
    said = int(re.search(r"about (\d+) frames? lost", error).group(1))
    assert abs(said - lost) <= 0.1 * len(damaged) + 2, (said, lost)


@pytest.mark.parametrize("field", ["signature", "size"])
def test_a_blf_object_header_damaged_is_skipped_to_the_next_container(capture, tmp_path, field):
    """A container's own header (outside the zlib data) damaged: the reader finds the next
    container by its signature and sizes, and reads on from there."""
    path, frames, containers = capture
    data = bytearray(path.read_bytes())
    c = 2
    at = containers[c][0]
    if field == "signature":
        data[at] ^= 0x04  # "LOBJ" → "HOBJ"
    else:
        data[at + 11] ^= 0x80  # the object's size, + 2 GiB
    damaged = tmp_path / "header.blf"
    damaged.write_bytes(data)

    got, error = _read(damaged)
    lost_container, ends, others = _split(frames, c)
    assert set(others) <= set(got), "a frame of another container was lost"
    assert set(got) <= set(others) | ends
    assert error is not None and error.startswith(f"{damaged}: damaged in 1 place, the first at byte {at} (")
    said = int(re.search(r"about (\d+) frames? lost", error).group(1))
    assert abs(said - len(lost_container)) <= 0.2 * len(lost_container), said


def test_a_damaged_blf_replays_every_readable_frame_and_says_what_was_lost(capture, tmp_path, capsys):
    path, _, containers = capture
    data = path.read_bytes()
    at, size = containers[1]
    bit, _ = _flip_until(data, at, size, lambda e: "incorrect data check" in e)
    bad = bytearray(data)
    bad[bit // 8] ^= 1 << bit % 8
    flipped = tmp_path / "flipped.blf"
    flipped.write_bytes(bad)
    rc = main(["replay", str(flipped), "--rerun", "none", "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and f"{flipped}: damaged in 1 place" in err[0], err
    rows = (tmp_path / "out" / "estimates.csv").read_text().splitlines()
    assert float(rows[-1].split(",")[0]) > 590  # to the end of the ten minutes
