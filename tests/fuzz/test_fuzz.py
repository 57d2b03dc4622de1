"""The fuzz targets in the test suite: every saved finding replayed (a regression test each),
the seeds read as what they are, and each target fuzzed for a bounded time (atheris).

The fuzzing budget of a whole test run is CI_FUZZ_SECONDS, shared by the targets; longer
runs are ``python3 dev.py fuzz`` (fuzz_run.py).
"""

from __future__ import annotations

import tomllib
import traceback
from pathlib import Path

import pytest
from fuzz_run import CRASHES, SEEDS, TARGET_NAMES, as_text, from_text, fuzz, in_process, replay
from fuzz_targets import TARGETS, capture_suffix, mutate_toml, prepare, to_toml

from hil.config.filter import load_filter
from hil.config.scenario import load_scenario
from hil.io.capture import read_capture

CI_FUZZ_SECONDS = 60  # the whole run's fuzzing; the test suite takes ~26 min without it


# Findings not fixed yet, each with why: strict, so a fix makes its test fail until the mark goes.
OPEN_FINDINGS: dict[str, str] = {}


def saved(folder: Path) -> list[Path]:
    return sorted(p for p in folder.glob("*/*") if p.is_file() and not p.name.startswith("."))


def findings() -> list:
    """Every saved finding, the open ones marked as expected to fail."""
    out = []
    for p in saved(CRASHES):
        name = f"{p.parent.name}/{p.name}"
        marks = [pytest.mark.xfail(reason=OPEN_FINDINGS[name], strict=True)] if name in OPEN_FINDINGS else []
        out.append(pytest.param(p, id=name, marks=marks))
    return out


def test_a_finding_printed_as_text_is_its_input():
    data = bytes(range(256)) * 20
    assert from_text(as_text(data)) == data and len(as_text(data)) < len(data) / 4


def test_the_structured_toml_mutations_are_toml_and_change_the_document():
    seed = (SEEDS / "toml" / "flight-filter.toml").read_bytes()
    doc = tomllib.loads(seed.decode())
    assert tomllib.loads(to_toml(doc)) == doc
    mutated = [mutate_toml(seed, s) for s in range(200)]
    assert all(tomllib.loads(m.decode()) != doc for m in mutated[:50] if m is not None and b"nan" not in m)
    assert sum(m is not None for m in mutated) == 200


def test_every_target_has_seeds_and_a_crash_folder():
    assert set(TARGETS) == set(TARGET_NAMES)
    for name in TARGET_NAMES:
        assert any((SEEDS / name).iterdir()), f"no seeds for {name}"
        assert (CRASHES / name).is_dir()


@pytest.mark.parametrize("path", findings())
def test_a_saved_finding_no_longer_crashes_its_target(path, tmp_path):
    if not in_process(path):  # a hang or an out-of-memory: under libFuzzer's limits
        pytest.importorskip("atheris", reason="a timeout or out-of-memory input replays under atheris")
        out = replay(path.parent.name, path)
        assert out.returncode == 0, out.finding or out.log[-3000:]
        return
    one_input = prepare(path.parent.name, tmp_path)
    try:
        one_input(path.read_bytes())
    except Exception as exc:  # the finding, still there: say what and where
        frames = traceback.extract_tb(exc.__traceback__)
        where = " <- ".join(f"{Path(f.filename).name}:{f.lineno}" for f in reversed(frames[-4:]))
        pytest.fail(f"{type(exc).__name__}: {exc} at {where}", pytrace=False)


@pytest.mark.parametrize("path", saved(SEEDS), ids=lambda p: f"{p.parent.name}/{p.name}")
def test_every_seed_is_read_whole_without_a_finding(path, tmp_path):
    """A seed the reader refused would teach the fuzzer nothing about what lies beyond."""
    data = path.read_bytes()
    prepare(path.parent.name, tmp_path / "work")(data)
    if path.parent.name == "capture":
        capture = tmp_path / f"seed{capture_suffix(data)}"
        capture.write_bytes(data[1:])
        assert len(list(read_capture(capture))) >= 15
    else:
        loaded = tmp_path / "work" / "filters" / "seed.toml"
        loaded.write_bytes(data)
        (load_scenario if path.name == "scenario.toml" else load_filter)(loaded)


@pytest.mark.parametrize("name", TARGET_NAMES)
def test_fuzzing_for_a_while_finds_no_crash(name, tmp_path):
    pytest.importorskip("atheris", reason="atheris has no wheel for this platform (pyproject's test extras)")
    seconds = CI_FUZZ_SECONDS // len(TARGET_NAMES)
    out = fuzz(name, seconds, tmp_path / "corpus", tmp_path / "artifacts")
    if out.returncode == 0:
        assert out.runs > 0, out.log[-2000:]
        return
    if out.artifact is None:
        pytest.fail(f"{name}: fuzzing stopped with status {out.returncode}:\n{out.log[-3000:]}")
    data = out.artifact.read_bytes()
    pytest.fail(
        f"{name}: {out.finding}\n"
        f"found in {out.seconds:.0f} s; to keep its input ({len(data)} bytes) as a regression test:\n"
        f"python3 dev.py fuzz --save {name} {out.artifact.name} {as_text(data)}",
        pytrace=False,
    )
