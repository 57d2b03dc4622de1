"""Runs the fuzz targets for a while each, by hand:

    python3 dev.py fuzz [SECONDS] [TARGET ...]     # or: make fuzz [FUZZ_SECONDS=N]
    python3 dev.py fuzz --save TARGET NAME TEXT    # a finding the test suite printed, kept

Each target (all by default: capture, toml) runs SECONDS (default 600) in a process of its
own (``fuzz.py``). Its corpus grows in ``.cache/fuzz/TARGET/`` from one run to the next,
starting from the seeds in ``tests/fuzz/corpus/TARGET/``; each crash, timeout or
out-of-memory input goes to ``tests/fuzz/crashes/TARGET/``, where ``test_fuzz.py`` replays
it in every test run: commit it with its fix. A target that crashed starts again, so the
time is spent looking for more; a finding already kept (the same exception raised at the
same line) is not kept again.

The test suite runs each target for a bounded time through :func:`fuzz` (test_fuzz.py).
"""

from __future__ import annotations

import base64
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
TARGET_NAMES = ("capture", "toml")
SEEDS = HERE / "corpus"
CRASHES = HERE / "crashes"
WORK = REPO / ".cache" / "fuzz"
MAX_LEN = {"capture": 16384, "toml": 8192}  # bytes: a few times the largest seed
INPUT_TIMEOUT_S = 20  # one input taking longer is a finding (a hang)
RSS_LIMIT_MB = 2048  # a process growing beyond it is a finding (an unbounded read)
LONG_RUN_S = 300  # from this long on, asammdf is instrumented too (it costs ~30 s at start)
MIN_RESTART_S = 60  # a target that crashed starts again only with this much of its time left


@dataclass
class Outcome:
    """What one fuzzing process ended with: its exit status (0: nothing found), the input it
    saved for a finding, what the finding was (one line) and its log."""

    target: str
    returncode: int
    artifact: Path | None
    finding: str
    log: str
    seconds: float = 0.0
    runs: int = 0
    extra: list[str] = field(default_factory=list)


# Linux keeps a process's peak RSS across exec, and libFuzzer's -rss_limit_mb reads the peak:
# started straight from a test run of a few GB, the fuzzer would stop at once, out of memory.
# Started by a small Python process in between, it starts from its own.
LAUNCHER = [sys.executable, "-c", "import subprocess, sys; sys.exit(subprocess.call(sys.argv[1:]) & 0xFF)"]


def _run(cmd: list[str], timeout_s: float) -> tuple[int, str]:
    """``cmd`` through :data:`LAUNCHER`, in a session of its own (killed whole at the timeout)
    and a temporary folder of its own (libFuzzer ends with _exit, so the target cannot clean
    up): its exit status and its output."""
    with tempfile.TemporaryDirectory(prefix="hil-fuzz-") as tmp:
        proc = subprocess.Popen(
            LAUNCHER + cmd,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            errors="replace",
            cwd=REPO,
            env={**os.environ, "TMPDIR": tmp},
            start_new_session=True,
        )
        try:
            log, _ = proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            log, _ = proc.communicate()
    return proc.returncode, log


def command(target: str, seconds: int, corpus: Path, artifacts: Path) -> list[str]:
    return [
        sys.executable,
        str(HERE / "fuzz.py"),
        target,
        *(["--asammdf"] if target == "capture" and seconds >= LONG_RUN_S else []),
        f"-max_total_time={seconds}",
        f"-timeout={INPUT_TIMEOUT_S}",
        f"-rss_limit_mb={RSS_LIMIT_MB}",
        f"-max_len={MAX_LEN[target]}",
        f"-artifact_prefix={artifacts}/",
        "-print_final_stats=1",
        str(corpus),
        str(SEEDS / target),
    ]


def finding_of(log: str) -> str:
    """A finding in one line, from libFuzzer's log: the exception and the last frame it
    passed (file:line), or libFuzzer's verdict (a timeout with the innermost frame it was
    in, an out-of-memory)."""
    lines = log.splitlines()
    frame = r'\s*File "(.+)", line (\d+),? in (\S+)'
    if "=== Uncaught Python exception: ===" in log:
        at = next(i for i, line in enumerate(lines) if "=== Uncaught Python exception: ===" in line)
        exception = lines[at + 1].strip()
        frames = [m.groups() for line in lines[at:] if (m := re.match(frame, line))]
        where = ""
        if frames:
            path, line, func = _ours(frames)
            where = f" at {_short(path)}:{line} ({func})"
        return f"{exception[:200]}{where}"
    verdict = next(
        (line.split("ERROR: libFuzzer:", 1)[1].strip() for line in lines if "ERROR: libFuzzer:" in line), ""
    )
    if verdict.startswith("timeout") and "Current thread" in log:  # its stack, innermost first
        at = next(i for i, line in enumerate(lines) if line.startswith("Current thread"))
        m = next((m for line in lines[at:] if (m := re.match(frame, line))), None)
        if m:
            return f"{verdict} in {_short(m.group(1))} ({m.group(3)})"
    return verdict


def signature(finding: str) -> str:
    """What tells two findings apart: the exception's type and where it was raised (its
    message may hold a path or a size that differ from one input to the next); for a hang,
    the function it was in."""
    if m := re.match(r"timeout after \d+ seconds in (\S+) \((\S+)\)", finding):
        return f"timeout in {m.group(1)} ({m.group(2)})"
    if finding.startswith("out-of-memory"):
        return "out-of-memory"
    m = re.match(r"(?:[\w.]+\.)?(\w+)(?::.*)? at (\S+:\d+) \(", finding)
    return f"{m.group(1)} at {m.group(2)}" if m else finding


def replay(target: str, path: Path) -> Outcome:
    """One saved input through ``target`` under libFuzzer's time and memory limits: the way
    to replay a timeout or an out-of-memory (in this process it would hang, or take it all)."""
    cmd = [
        sys.executable,
        str(HERE / "fuzz.py"),
        target,
        f"-timeout={INPUT_TIMEOUT_S}",
        f"-rss_limit_mb={RSS_LIMIT_MB}",
        str(path),
    ]
    returncode, log = _run(cmd, 600)
    return Outcome(target, returncode, None, finding_of(log) if returncode else "", log)


def in_process(path: Path) -> bool:
    """Whether a saved input is replayed in the caller's process: a crash is; a timeout or an
    out-of-memory goes through :func:`replay`."""
    return not path.name.startswith(("timeout-", "oom-", "slow-unit-"))


def saved_signatures(target: str) -> set[str]:
    """The findings of the inputs saved for ``target``, replayed as test_fuzz.py does."""
    import traceback

    from fuzz_targets import prepare

    found = set()
    with tempfile.TemporaryDirectory() as tmp:
        one_input = prepare(target, Path(tmp))
        for path in sorted((CRASHES / target).glob("[!.]*")):
            if not in_process(path):
                found.add(signature(replay(target, path).finding))
                continue
            try:
                one_input(path.read_bytes())
            except Exception as exc:
                frames = [
                    (f.filename, str(f.lineno), f.name) for f in traceback.extract_tb(exc.__traceback__)
                ]
                path, line, _ = _ours(frames)
                found.add(f"{type(exc).__name__} at {_short(path)}:{line}")
    return found - {""}


def _ours(frames: list[tuple[str, str, str]]) -> tuple[str, str, str]:
    """Of a traceback's (path, line, function), innermost last: the innermost in the
    project's packages, where a fix would go (else the innermost)."""
    packages = [REPO / name for name in ("hil", "estimator", "sim_bus")]
    mine = [f for f in frames if any(Path(f[0]).is_relative_to(pkg) for pkg in packages)]
    return (mine or frames)[-1]


def _short(path: str) -> str:
    """A traceback's path from site-packages or from the repository."""
    p = Path(path)
    if "site-packages" in p.parts:
        return "/".join(p.parts[p.parts.index("site-packages") + 1 :])
    return str(p.relative_to(REPO)) if p.is_relative_to(REPO) else path


def fuzz(target: str, seconds: int, corpus: Path, artifacts: Path) -> Outcome:
    """Target ``target`` under libFuzzer for ``seconds`` or until its first finding."""
    corpus.mkdir(parents=True, exist_ok=True)
    artifacts.mkdir(parents=True, exist_ok=True)
    before = set(artifacts.iterdir())
    start = time.monotonic()
    returncode, log = _run(command(target, seconds, corpus, artifacts), seconds + 300)  # + start-up
    new = sorted(set(artifacts.iterdir()) - before)
    runs = re.findall(r"stat::number_of_executed_units:\s*(\d+)", log)
    return Outcome(
        target,
        returncode,
        new[0] if new else None,
        finding_of(log) if returncode else "",
        log,
        time.monotonic() - start,
        int(runs[-1]) if runs else 0,
    )


def as_text(data: bytes) -> str:
    """An input as one line of text (zlib, then base64) for a log; :func:`from_text` undoes it."""
    return base64.b64encode(zlib.compress(data, 9)).decode()


def from_text(text: str) -> bytes:
    return zlib.decompress(base64.b64decode(text))


def save(target: str, name: str, text: str) -> Path:
    path = CRASHES / target / Path(name).name
    path.write_bytes(from_text(text))
    return path


def main(argv: list[str]) -> int:
    if argv[:1] == ["--save"] and len(argv) == 4 and argv[1] in TARGET_NAMES:
        print(f"fuzz: saved {save(*argv[1:]).relative_to(REPO)}")
        return 0
    seconds = int(argv.pop(0)) if argv and argv[0].isdigit() else 600
    names = argv or list(TARGET_NAMES)
    unknown = [n for n in names if n not in TARGET_NAMES]
    if unknown or seconds <= 0:
        print(
            f"usage: fuzz [SECONDS > 0] [TARGET ...], TARGET one of {', '.join(TARGET_NAMES)}",
            file=sys.stderr,
        )
        return 2
    found = 0
    for name in names:
        seen = saved_signatures(name)  # already kept, fixed or not
        deadline = time.monotonic() + seconds
        print(f"fuzz: {name} for {seconds} s (corpus .cache/fuzz/{name}/)", flush=True)
        while (left := int(deadline - time.monotonic())) >= min(seconds, MIN_RESTART_S):
            out = fuzz(name, left, WORK / name, CRASHES / name)
            (WORK / f"{name}.log").write_text(out.log)
            if out.returncode == 0:
                print(f"fuzz: {name}: nothing found in {out.runs} inputs", flush=True)
                break
            if out.artifact is None:  # e.g. SIGALRM while libFuzzer handled a crash, on a loaded machine
                print(
                    f"fuzz: {name} stopped with status {out.returncode}, no input saved: {out.finding or 'see its log'}"
                )
                if not out.finding:
                    break
                continue
            if signature(out.finding) in seen:
                out.artifact.unlink()  # one input per finding is enough
                print(f"fuzz: {name}: found again (not kept): {signature(out.finding)}", flush=True)
                continue
            seen.add(signature(out.finding))
            found += 1
            print(f"fuzz: {name}: {out.finding}\n      saved as {out.artifact.relative_to(REPO)}", flush=True)
    if found:
        print(f"fuzz: {found} finding(s); each is replayed by tests/fuzz/test_fuzz.py until fixed")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
