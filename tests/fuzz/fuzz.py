"""One fuzz target under atheris (libFuzzer's coverage-guided search):

    python tests/fuzz/fuzz.py TARGET [--asammdf] [libFuzzer options] [CORPUS_DIR ...]

TARGET is a name of fuzz_targets.TARGETS. ``fuzz_run.py`` (``python3 dev.py fuzz``) and the
test suite start this with the corpora, time and limits to use; by hand it takes libFuzzer's
options as they are (``-max_total_time=60``, ``-runs=N``, a crash file to replay it); the
first CORPUS_DIR gets the inputs it finds, so give a scratch folder before the seeds.

The project's code and the parsers a target reaches (python-can and sqlite3 for captures,
tomllib for TOML) are instrumented for coverage, except the modules numba compiles
(atheris's probes in a function's bytecode break numba's compiling of it). ``--asammdf``
instruments asammdf too, for MF4 captures: it costs half a minute at start, so only long
runs take it. The TOML target gets a dictionary of the files' section and field names and of
values of the wrong kind (fuzz_targets.toml_dictionary), and half its mutations are made on
the parsed document (fuzz_targets.mutate_toml): byte mutations seldom turn a quoted path
into a number and still parse.
"""

from __future__ import annotations

import json
import signal
import sys
import tempfile
from pathlib import Path

import atheris

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

INSTRUMENTED = {"capture": ["hil", "can", "sqlite3"], "toml": ["hil", "tomllib"]}


def compiled_modules() -> list[str]:
    """The project's modules that compile with numba (hil.jit and those importing it)."""
    root = HERE.parents[1]
    return [
        ".".join(path.relative_to(root).with_suffix("").parts)
        for path in sorted((root / "hil").rglob("*.py"))
        if path.name == "jit.py" or "from hil.jit import" in path.read_text(encoding="utf-8")
    ]


def main() -> None:
    if len(sys.argv) < 2 or sys.argv[1] not in INSTRUMENTED:
        sys.exit(
            f"usage: fuzz.py TARGET [--asammdf] [libFuzzer options], TARGET one of {', '.join(INSTRUMENTED)}"
        )
    name = sys.argv.pop(1)
    asammdf = "--asammdf" in sys.argv
    if asammdf:
        sys.argv.remove("--asammdf")
    include = INSTRUMENTED[name] + ["fuzz_targets"] + (["asammdf"] if asammdf else [])
    with atheris.instrument_imports(include=include, exclude=compiled_modules()):
        import fuzz_targets

        from hil.io.mf4 import load_asammdf

        load_asammdf()  # python-can's MF4 reader, with asammdf (instrumented if asked)
    folder = Path(tempfile.mkdtemp(prefix=f"hil-fuzz-{name}-"))
    if name == "toml" and not any(a.startswith("-dict=") for a in sys.argv):
        tokens = fuzz_targets.toml_dictionary()
        (folder / "toml.dict").write_text("".join(f"{json.dumps(t)}\n" for t in tokens))
        sys.argv.insert(1, f"-dict={folder / 'toml.dict'}")
    target = fuzz_targets.prepare(name, folder / "work")

    def one_input(data: bytes) -> None:
        try:
            target(data)
        except BaseException:
            # libFuzzer's alarm (its -timeout) firing while it saves the input would kill the
            # process first (seen on a loaded machine): blocked from here to its exit.
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGALRM})
            raise

    fuzz_targets.warm_up()
    if name == "toml":  # half the mutations structured (fuzz_targets.mutate_toml), half libFuzzer's

        def mutate(data: bytes, max_size: int, seed: int) -> bytes:
            out = fuzz_targets.mutate_toml(data, seed) if seed % 2 else None
            return out if out is not None and len(out) <= max_size else atheris.Mutate(data, max_size)

        atheris.Setup(sys.argv, one_input, custom_mutator=mutate)
    else:
        atheris.Setup(sys.argv, one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
