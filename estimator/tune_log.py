"""The evaluations log of a tuning (``hil tune``'s evaluations.jsonl): a header line naming
the run it is of, then one JSON line per evaluation as it finishes, each flushed and fsynced,
so that an interrupted or killed run keeps every evaluation it made but the line being
written. ``--resume`` reads them back (:func:`read_log`) and the search takes them instead
of evaluating their points again (estimator.tune.Objective's ``known``).

The header holds what the evaluations and the search's path depend on: the decoded frames and
truth of each capture and the filter (as digests), the parameters, burn-in, objective and
search settings. A log of another run is refused, naming the first difference.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import numpy as np

from estimator.tune import Objective
from estimator.tune_eval import Evaluation, Recording, Setup
from estimator.tune_params import Parameter, values_of
from hil.errors import HilError, write_error
from hil.io.folders import check_output_path, open_output
from hil.io.textio import open_input

LOG_NAME = "evaluations.jsonl"
FORMAT = "hil tune evaluations 1"
MAX_LOG_LINE_BYTES = 1 << 20  # a header of many captures' names; an evaluation is ~600 bytes
MAX_LOG_LINES = 1_000_000  # far beyond any budget (a 64² grid and 10,000 Nelder–Mead evaluations)
# The search settings of a header, by the option that sets them (for the one line refusing a log).
SEARCH_OPTIONS = {
    "methods": "--method",
    "grid_points": "--grid-points",
    "max_evals": "--max-evals",
    "design_points": "--design-points",
    "design": "--design",
}
# Evaluation's figures, as the log names them (nis_cost too, for a reader: J_NIS, derived).
FIGURES = ("armse", "armse_whole_run", "nll", "nis_mean", "convergence_time_s")


# ----------------------------------------------------------------------------- what run it is


def _digest_arrays(h: Any, arrays: Sequence[np.ndarray]) -> None:
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())


def recording_digest(rec: Recording) -> str:
    """SHA-256 of what an evaluation reads of a capture: its decoded frames (so the bus profile
    that decoded them too), its truth and what the bus carries."""
    h = hashlib.sha256()
    _digest_arrays(h, [rec.kinds, rec.stamps_s, rec.values])
    truth = rec.truth or {}
    h.update(json.dumps(sorted(truth)).encode())
    _digest_arrays(h, [truth[k] for k in sorted(truth)])
    h.update(repr((rec.saturation, rec.gyro_temperature, rec.mission_clock)).encode())
    return h.hexdigest()


def filter_digest(setup: Setup) -> str:
    """SHA-256 of the filter as loaded (every value, its scenario's among them; not its path)."""
    return hashlib.sha256(repr(dataclasses.replace(setup.cfg, source="")).encode()).hexdigest()


def run_identity(
    setup: Setup, objective: str, search: dict[str, object], filter_path: Path
) -> dict[str, Any]:
    """The header's account of a run: what its evaluations and its search's path depend on
    (the paths are there for the reader; the digests are what is compared). As JSON gives it
    back: lists, not tuples."""
    identity = {
        "captures": [{"path": str(r.path), "sha256": recording_digest(r)} for r in setup.recordings],
        "filter": {"path": str(filter_path), "sha256": filter_digest(setup)},
        "params": [p.name for p in setup.params],
        "burn_in_s": setup.burn_in_s,
        "objective": objective,
        "search": search,
    }
    return json.loads(json.dumps(identity))  # type: ignore[no-any-return]


def _at(d: object, *keys: str | int) -> object:
    """``d[k1][k2]…``, or None where a hand-edited header has no such entry."""
    for k in keys:
        if isinstance(d, dict) and isinstance(k, str):
            d = d.get(k)
        elif isinstance(d, list) and isinstance(k, int) and k < len(d):
            d = d[k]
        else:
            return None
    return d


def identity_mismatch(logged: object, now: dict[str, Any]) -> str | None:
    """The first way the run a log is of (``logged``, its header's) differs from this one
    (:func:`run_identity`), in words; None if it is this one."""
    was = _at(logged, "captures")
    was = was if isinstance(was, list) else []
    this = now["captures"]
    for i, b in enumerate(this):
        if i < len(was) and _at(was, i, "sha256") != b["sha256"]:
            return f"its capture {_at(was, i, 'path')} is not {b['path']} (their frames or truth differ)"
    if len(was) != len(this):
        return f"it tuned over {len(was)} capture(s), this run over {len(this)}"
    if _at(logged, "filter", "sha256") != now["filter"]["sha256"]:
        return (
            f"its filter {_at(logged, 'filter', 'path')} is not {now['filter']['path']} (their values differ)"
        )
    for key, option in (("params", "--params"), ("burn_in_s", "--burn-in"), ("objective", "--objective")):
        if _at(logged, key) != now[key]:
            return f"it had {option} {_option_text(_at(logged, key))}, this run {_option_text(now[key])}"
    for key, value in now["search"].items():
        if _at(logged, "search", key) != value:
            was_value = _option_text(_at(logged, "search", key))
            return f"it had {SEARCH_OPTIONS.get(key, key)} {was_value}, this run {_option_text(value)}"
    return None


def _option_text(value: object) -> str:
    return ",".join(value) if isinstance(value, list) else str(value)


# ----------------------------------------------------------------------------- one evaluation a line


def _number(x: float) -> float | str | None:
    """A figure as strict JSON keeps it: NaN (no truth) as null, an infinity (a filter that
    diverged) as "inf" or "-inf", a finite one to its last bit."""
    if math.isnan(x):
        return None
    return x if math.isfinite(x) else ("inf" if x > 0 else "-inf")


def _figure(v: object) -> float:
    if v is None:
        return math.nan
    if v in ("inf", "-inf"):
        return float(v)  # type: ignore[arg-type]
    if isinstance(v, int | float) and not isinstance(v, bool):
        return float(v)
    raise ValueError(f"{v!r} is not a figure")


def evaluation_record(ev: Evaluation) -> dict[str, Any]:
    """One evaluation as its log line holds it: the point (log10) and the values it stands for,
    and every figure the evaluation gives."""
    return {
        "point": list(ev.point),
        "values": ev.values,
        **{name: _number(getattr(ev, name)) for name in FIGURES},
        "nis_cost": _number(ev.nis_cost),
        "updates": ev.updates,
    }


def evaluation_from_record(record: object, params: tuple[Parameter, ...]) -> Evaluation:
    """A log line's evaluation again, as it was made; ValueError if it is not one of
    ``params``' (its values are those of its point, as the tuner made them)."""
    if not isinstance(record, dict):
        raise ValueError("not a JSON object")
    point = record.get("point")
    if not isinstance(point, list) or len(point) != len(params):
        raise ValueError(f"its point is not {len(params)} numbers")
    coords = tuple(_figure(v) for v in point)
    if not all(math.isfinite(v) for v in coords):
        raise ValueError("its point is not finite")
    updates = record.get("updates")
    if not isinstance(updates, int) or isinstance(updates, bool) or updates < 0:
        raise ValueError("its updates are not a count")
    figures = {name: _figure(record.get(name)) for name in FIGURES}
    return Evaluation(point=coords, values=values_of(params, coords), updates=updates, **figures)


# ----------------------------------------------------------------------------- the file


@dataclass(frozen=True)
class LoggedRun:
    """What a log holds: its evaluations by point (estimator.tune.Objective.key), its lines
    read, and where its last complete line ends (a line a kill cut is dropped there)."""

    evaluations: dict[tuple[float, ...], Evaluation]
    lines: int
    end_bytes: int


def read_log(path: Path, identity: dict[str, Any], params: tuple[Parameter, ...]) -> LoggedRun:
    """The evaluations of the log at ``path``, if it is of the run ``identity`` describes; else,
    or for a line that is not an evaluation, one line naming the log (and the line). A last
    line without its newline is the one a kill cut, and left out."""
    evaluations: dict[tuple[float, ...], Evaluation] = {}
    end = 0
    with open_input(path, "evaluations log") as f:
        for number in range(1, MAX_LOG_LINES + 2):
            try:
                raw = f.readline(MAX_LOG_LINE_BYTES + 1)
            except OSError as exc:
                raise HilError(f"{path}, line {number}: cannot read ({exc.strerror})") from None
            if not raw.endswith(b"\n"):
                if len(raw) > MAX_LOG_LINE_BYTES:
                    raise HilError(f"{path}, line {number}: longer than {MAX_LOG_LINE_BYTES} bytes")
                break  # the end, or the line a kill cut
            if number > MAX_LOG_LINES:
                raise HilError(f"{path}: more than {MAX_LOG_LINES} lines: more than a tuning evaluates")
            try:
                record = json.loads(raw)
                if number == 1:
                    _check_header(path, record, identity)
                else:
                    ev = evaluation_from_record(record, params)
                    evaluations.setdefault(Objective.key(ev.point), ev)
            except (ValueError, UnicodeDecodeError) as exc:
                what = "not the header of a hil tune log" if number == 1 else "not an evaluation of this run"
                raise HilError(f"{path}, line {number}: {what} ({exc})") from None
            end += len(raw)
    if end == 0:
        raise HilError(f"{path}: no header line; not a hil tune log (start again with --force)")
    return LoggedRun(evaluations, number - 1, end)


def _check_header(path: Path, header: object, identity: dict[str, Any]) -> None:
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise ValueError(f"expected format {FORMAT!r}")
    differs = identity_mismatch(header.get("run"), identity)
    if differs:
        raise HilError(
            f"{path}: the log is of another tuning: {differs}; resume only the run it logs, "
            "or start again with --force"
        )


class EvaluationLog:
    """The log being written: a new one (its header first), or, with ``resume_at``, an existing
    one cut to its last complete line and appended to; opened at the first evaluation, so a
    run that ends before one (a mistake in what was given) leaves none. Each line is flushed
    and fsynced as it is written. A context manager: closed on exit. ``written``: evaluations
    in the log."""

    def __init__(self, path: Path, identity: dict[str, Any], *, resume_at: LoggedRun | None = None) -> None:
        self.path, self._identity, self._resume_at = path, identity, resume_at
        self._file: IO[str] | None = None
        self.written = 0 if resume_at is None else resume_at.lines - 1

    def _open(self) -> IO[str]:
        try:
            if self._resume_at is None:
                # At its name from the start: every evaluation must survive a SIGKILL.
                self._file = open_output(self.path, "w", in_place=True, encoding="utf-8")
                self._line({"format": FORMAT, "run": self._identity})
            else:
                check_output_path(self.path)  # never appended to through a link
                fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_NOFOLLOW | os.O_CLOEXEC)
                os.ftruncate(fd, self._resume_at.end_bytes)  # a line a kill cut goes
                self._file = os.fdopen(fd, "a", encoding="utf-8")
        except OSError as exc:
            raise HilError(f"{self.path}: cannot write the evaluations log ({exc.strerror})") from None
        return self._file

    def _line(self, record: dict[str, Any]) -> None:
        f = self._file or self._open()
        try:
            f.write(json.dumps(record, allow_nan=False) + "\n")
            f.flush()
            os.fsync(f.fileno())  # on disk now: a kill, or a crash of the machine, keeps it
        except OSError as exc:
            raise write_error(self.path, exc) from None

    def write(self, ev: Evaluation) -> None:
        """One finished evaluation."""
        self._line(evaluation_record(ev))
        self.written += 1

    def close(self) -> None:
        if self._file is not None and not self._file.closed:
            try:
                self._file.close()
            except OSError as exc:
                raise write_error(self.path, exc) from None

    def __enter__(self) -> EvaluationLog:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
