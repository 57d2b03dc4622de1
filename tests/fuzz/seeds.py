"""Writes the fuzzers' seed corpus, tests/fuzz/corpus/: small real files for the fuzzers to
start from. Run by hand after a change to a format (``python3 dev.py python
tests/fuzz/seeds.py``); the files it writes are committed.

The captures are half a second of the emulator's frames and a few odd ones (a foreign
identifier, an extended one, a short frame, a remote and an error frame) written by
python-can's own writers; the TOML files are the shipped scenario and filters and the
smallest filter file.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

import can

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from fuzz_targets import CAPTURE_SUFFIXES, capture_input  # noqa: E402

from hil.config.scenario import load_scenario, with_overrides  # noqa: E402
from hil.icd.profile import icd_codec  # noqa: E402
from hil.io.mf4 import load_asammdf  # noqa: E402
from hil.resources import DEFAULT_FILTER, FLIGHT_FILTER, SEED_SCENARIO  # noqa: E402
from sim_bus.emulator import Emulator  # noqa: E402

CORPUS = HERE / "corpus"
SECONDS = 0.5
SMALL_FILTER = """[model]
scenario = "../scenarios/seed.toml"

[noise]
q_att_per_s = 1e-10
q_rate_per_s = 1e-11
"""


def frames() -> list[can.Message]:
    codec = icd_codec()
    sc = with_overrides(load_scenario(SEED_SCENARIO), simulation={"duration_s": SECONDS})
    msgs = [m for _, instant in Emulator(sc, codec).frames(SECONDS, 1000.0) for m in instant]
    t = msgs[-1].timestamp
    msgs += [
        can.Message(timestamp=t + 0.001, arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False),
        can.Message(timestamp=t + 0.002, arbitration_id=0x1ABCDE0, data=bytes(8), is_extended_id=True),
        can.Message(timestamp=t + 0.003, arbitration_id=0x0A0, data=b"\x00" * 5, is_extended_id=False),
        can.Message(
            timestamp=t + 0.004, arbitration_id=0x0B0, is_remote_frame=True, dlc=8, is_extended_id=False
        ),
        can.Message(timestamp=t + 0.005, is_error_frame=True, is_extended_id=False),
    ]
    return msgs


def write_capture(path: Path, msgs: list[can.Message]) -> None:
    if path.suffix == ".mf4":
        load_asammdf()
    with can.Logger(str(path)) as writer:
        for msg in msgs:
            writer.on_message_received(msg)


def main() -> None:
    msgs = frames()
    shutil.rmtree(CORPUS, ignore_errors=True)
    (CORPUS / "capture").mkdir(parents=True)
    (CORPUS / "toml").mkdir(parents=True)
    with tempfile.TemporaryDirectory() as tmp:
        for suffix in CAPTURE_SUFFIXES:
            path = Path(tmp) / f"seed{suffix}"
            write_capture(path, msgs)
            (CORPUS / "capture" / path.name).write_bytes(capture_input(suffix, path.read_bytes()))
    for name, source in (
        ("scenario.toml", SEED_SCENARIO),
        ("seed-filter.toml", DEFAULT_FILTER),
        ("flight-filter.toml", FLIGHT_FILTER),
    ):
        shutil.copyfile(source, CORPUS / "toml" / name)
    (CORPUS / "toml" / "small-filter.toml").write_text(SMALL_FILTER)
    for path in sorted(CORPUS.rglob("*.*")):
        print(f"{path.relative_to(HERE)}: {path.stat().st_size} bytes")


if __name__ == "__main__":
    main()
