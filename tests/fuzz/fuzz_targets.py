"""The fuzz targets: functions of one input (bytes) that return quietly or raise a finding.

Each target is what a user's file meets: the capture readers (as ``hil replay`` reads a
capture: hil.io.capture's blocks through a receiver, and its frames one by one) and the
scenario and filter loaders. Bad input may raise only :class:`hil.errors.HilError` (one line,
exit status 2); anything else escaping a target is a finding. The atheris driver
(``fuzz.py``) and the regression test (``test_fuzz.py``) both call them; this module does not
import atheris.
"""

from __future__ import annotations

import dataclasses
import shutil
import typing
from collections.abc import Callable
from contextlib import suppress
from pathlib import Path

import can

from hil.config.faults import Fault
from hil.config.filter import FilterConfig, load_filter
from hil.config.scenario import Scenario, load_scenario
from hil.errors import HilError
from hil.icd.codec import Codec
from hil.icd.receiver import Receiver, frames_to_block
from hil.io.capture import read_blocks, read_capture
from hil.resources import SEED_SCENARIO

# A capture input's first byte picks the format (its index here, modulo); the rest is the file.
CAPTURE_SUFFIXES = (".log", ".asc", ".csv", ".trc", ".blf", ".db", ".mf4")
BLOCK_FRAMES = 64  # small blocks: a cut after a few frames still meets the block path twice

_CODEC = Codec.load()


def capture_input(suffix: str, content: bytes) -> bytes:
    """The input of the capture target that reads ``content`` as a ``suffix`` capture."""
    return bytes((CAPTURE_SUFFIXES.index(suffix),)) + content


def capture_suffix(data: bytes) -> str:
    return CAPTURE_SUFFIXES[data[0] % len(CAPTURE_SUFFIXES)]


def fuzz_capture(data: bytes, folder: Path) -> None:
    """``data[1:]`` as a capture of the format ``data[0]`` picks, read both ways."""
    if not data:
        return
    path = folder / f"capture{capture_suffix(data)}"
    for old in folder.iterdir():  # SQLite's journal and the like, from the last input
        old.unlink()
    path.write_bytes(data[1:])
    rx = Receiver(_CODEC)
    with suppress(HilError):
        for block in read_blocks(path, BLOCK_FRAMES):
            rx.accept_block(block)
    with suppress(HilError):
        for msg in read_capture(path):
            rx.accept(msg)


def toml_folder(folder: Path) -> Path:
    """A scenario beside the filters' folder, where a filter file's ``[model] scenario =
    "../scenarios/seed.toml"`` (the shipped filters' own) finds it."""
    (folder / "scenarios").mkdir(exist_ok=True)
    (folder / "filters").mkdir(exist_ok=True)
    shutil.copyfile(SEED_SCENARIO, folder / "scenarios" / "seed.toml")
    return folder / "filters"


def fuzz_toml(data: bytes, folder: Path) -> None:
    """``data`` as a scenario file and as a filter file."""
    path = folder / "filters" / "fuzz.toml"
    path.write_bytes(data)
    for load in (load_scenario, load_filter):
        with suppress(HilError):
            load(path)


# Values a hand-written file may hold where another is expected: the mutations libFuzzer
# makes of bytes seldom turn a quoted path into a number.
TOML_VALUES = (
    "42", "-1", "0", "1e300", "-1e300", "1e-300", "nan", "inf", "-inf", "true", '"text"', '""', "[]",
    "[1, 2, 3]", "[[1, 0, 0], [0, 1, 0], [0, 0, 1]]", "{}", '"."', '"/"', '"/dev/null"',
    '"../scenarios/seed.toml"', "1979-05-27T07:32:00Z", "[[faults]]",
)  # fmt: skip


def toml_dictionary() -> list[str]:
    """libFuzzer's dictionary for the TOML target: every section and field name the scenario
    and filter files know (as ``[name]`` and ``name = ``), and :data:`TOML_VALUES`."""
    tokens: set[str] = set()

    def walk(cls: type) -> None:
        for f in dataclasses.fields(cls):
            tokens.add(f"{f.name} = ")
            typ = typing.get_type_hints(cls)[f.name]
            if dataclasses.is_dataclass(typ):
                tokens.add(f"[{f.name}]")
                walk(typ)

    walk(Scenario)
    walk(FilterConfig)
    walk(Fault)
    return sorted(tokens) + list(TOML_VALUES)


# name: (the target, how its working folder is made)
TARGETS: dict[str, tuple[Callable[[bytes, Path], None], Callable[[Path], object]]] = {
    "capture": (fuzz_capture, lambda folder: folder),
    "toml": (fuzz_toml, toml_folder),
}


def prepare(name: str, folder: Path) -> Callable[[bytes], None]:
    """Target ``name`` working in ``folder`` (made ready here), as a function of one input."""
    target, make_folder = TARGETS[name]
    folder.mkdir(parents=True, exist_ok=True)
    make_folder(folder)
    return lambda data: target(data, folder)


def warm_up() -> None:
    """Load what a first input would (numba's compiled receiver): not inside a fuzzer's
    per-input time limit."""
    Receiver(_CODEC).accept(can.Message(arbitration_id=0x0A0, data=bytes(8), is_extended_id=False))
    Receiver(_CODEC).accept_block(frames_to_block([can.Message(arbitration_id=0x0A0, data=bytes(8))]))
