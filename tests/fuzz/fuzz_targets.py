"""The fuzz targets: functions of one input (bytes) that return quietly or raise a finding.

Each target is what a user's file meets: the capture readers (as ``hil replay`` reads a
capture: hil.io.capture's blocks through a receiver, and its frames one by one) and the
scenario and filter loaders. Bad input may raise only :class:`hil.errors.HilError` (one line,
exit status 2); anything else escaping a target is a finding. The atheris driver
(``fuzz.py``) and the regression test (``test_fuzz.py``) both call them; this module does not
import atheris.
"""

from __future__ import annotations

import copy
import dataclasses
import datetime
import json
import math
import random
import re
import shutil
import tomllib
import typing
from collections.abc import Callable
from contextlib import suppress
from pathlib import Path

import can

from hil.config.faults import Fault
from hil.config.filter import FilterConfig, load_filter
from hil.config.scenario import Scenario, load_scenario
from hil.errors import HilError
from hil.icd.profile import icd_codec
from hil.icd.receiver import Receiver, frames_to_block
from hil.io.capture import read_blocks, read_capture
from hil.resources import SEED_SCENARIO

# A capture input's first byte picks the format (its index here, modulo); the rest is the file.
CAPTURE_SUFFIXES = (".log", ".asc", ".csv", ".trc", ".blf", ".db", ".mf4")
BLOCK_FRAMES = 64  # small blocks: a cut after a few frames still meets the block path twice

_CODEC = icd_codec()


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
TOML_VALUES: tuple[object, ...] = (
    42, -1, 0, 1e300, -1e300, 1e-300, math.nan, math.inf, -math.inf, True, "text", "", [], [1, 2, 3],
    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], [[]], {}, {"a": 1}, ".", "/", "/dev/null",
    "../scenarios/seed.toml", datetime.datetime(1979, 5, 27, 7, 32), [{"kind": "text"}],
)  # fmt: skip


def field_names() -> tuple[list[str], list[str]]:
    """Every section and every field name the scenario and filter files know."""
    sections: set[str] = set()
    fields: set[str] = set()

    def walk(cls: type) -> None:
        for f in dataclasses.fields(cls):
            fields.add(f.name)
            typ = typing.get_type_hints(cls)[f.name]
            if dataclasses.is_dataclass(typ):
                sections.add(f.name)
                walk(typ)

    for cls in (Scenario, FilterConfig, Fault):
        walk(cls)
    return sorted(sections | {"faults"}), sorted(fields)


def toml_dictionary() -> list[str]:
    """libFuzzer's dictionary for the TOML target: the names (as ``[name]`` and ``name = ``)
    and :data:`TOML_VALUES` as TOML."""
    sections, fields = field_names()
    return [f"[{s}]" for s in sections] + [f"{f} = " for f in fields] + [toml_value(v) for v in TOML_VALUES]


def toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string of these is a TOML basic string
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{toml_key(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, datetime.date | datetime.time):
        return v.isoformat()
    return str(v)


def toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def to_toml(doc: dict, prefix: str = "") -> str:
    """A TOML document of ``doc`` (what tomllib gives), tables as [sections], arrays of tables
    as [[sections]]."""

    def is_tables(v: object) -> bool:
        return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)

    out = [
        f"{toml_key(k)} = {toml_value(v)}\n"
        for k, v in doc.items()
        if not isinstance(v, dict) and not is_tables(v)
    ]
    for k, v in doc.items():
        name = f"{prefix}.{toml_key(k)}" if prefix else toml_key(k)
        if isinstance(v, dict):
            out.append(f"[{name}]\n{to_toml(v, name)}")
        elif is_tables(v):
            out += [f"[[{name}]]\n{to_toml(item, name)}" for item in v]
    return "".join(out)


def mutate_toml(data: bytes, seed: int) -> bytes | None:
    """A structured mutation of a TOML input (None if it is not TOML): one value replaced by
    another of any kind, a key dropped, or a known field added to a table."""
    try:
        doc = tomllib.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError, RecursionError):
        return None
    rng = random.Random(seed)
    tables: list[dict] = []

    def collect(d: dict) -> None:
        tables.append(d)
        for v in d.values():
            for t in v if isinstance(v, list) else [v]:
                if isinstance(t, dict):
                    collect(t)

    collect(doc)
    table = rng.choice(tables)
    sections, fields = field_names()
    op = rng.randrange(4)
    if op == 0 and table:  # a value of another kind
        table[rng.choice(list(table))] = copy.deepcopy(rng.choice(TOML_VALUES))
    elif op == 1 and table:
        del table[rng.choice(list(table))]
    elif op == 2:  # a known field, anywhere
        table[rng.choice(fields)] = copy.deepcopy(rng.choice(TOML_VALUES))
    else:  # a known section, or one section inside another
        table[rng.choice(sections)] = copy.deepcopy(rng.choice(tables)) if rng.random() < 0.5 else {}
    return to_toml(doc).encode()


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
