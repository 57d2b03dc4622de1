"""The TOML loader behind scenario and filter files: dataclass fields that declare what they
accept (:func:`spec`), and :func:`build_dataclass`, which checks a table against them with
errors that name the file and the field."""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from collections.abc import Callable
from dataclasses import field
from pathlib import Path
from typing import Any

import numpy as np

from hil.errors import HilError, ScenarioError
from hil.io.textio import decode_utf8, read_bounded

MAX_TOML_BYTES = 1 << 20
# The smallest principal moment of inertia: 10 g at 1 cm (a CubeSat's is ~0.007). Far below it
# the torques' rate changes outrun the RK4 step: moments of 1e-300 made a NaN truth.
MIN_MOMENT_KG_M2 = 1e-6
MAX_LINE_CHARS = 200  # a string of an array of lines (a TLE's line is 69)
MAX_ROWS = 16  # rows of an array of (-1, 3) rows: a polynomial's coefficients, far beyond any fit


def spec(
    *,
    lo: float | None = None,
    hi: float | None = None,
    shape: tuple[int, ...] | None = None,
    choices: tuple[str, ...] | None = None,
    default: Any = dataclasses.MISSING,
    lo_open: bool = False,
    lines: int | None = None,
    check: Callable[[np.ndarray], str | None] | None = None,
) -> Any:
    """A dataclass field that records what values it accepts, for the loader to check
    (``lo`` and ``hi`` bound each element of an array too; ``lines``: an array of that many
    strings, such as a TLE's two lines; ``check``: for an array, what else it must be, as the
    text of the problem or None, e.g. :func:`invertible_problem`)."""
    meta = {"lo": lo, "hi": hi, "shape": shape, "choices": choices, "lo_open": lo_open, "lines": lines}
    meta["check"] = check
    return field(default=default, metadata=meta)


def _expected(meta: dict[str, Any], typ: Any) -> str:
    if meta.get("choices"):
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    lo, hi = meta.get("lo"), meta.get("hi")
    if meta.get("shape"):
        shape = meta["shape"]
        within = f" within [{lo:g}, {hi:g}]" if lo is not None and hi is not None else ""
        if shape == (-1, 3):
            return f"a list of 1 to {MAX_ROWS} [x, y, z] rows of numbers{within}"
        return "an array of numbers of shape " + "×".join(str(s) for s in shape) + within
    if typ is bool:
        return "true or false"
    if typ is str:
        return "a string"
    kind = "an integer" if typ is int else "a number"
    if lo is not None and hi is not None:  # "(0, 1]" when 0 itself is refused, as the check does
        return f"{kind} in {'(' if meta.get('lo_open') else '['}{lo:g}, {hi:g}]"
    if lo is not None:
        return f"{kind} {'>' if meta.get('lo_open') else '≥'} {lo:g}"
    return kind


def shown(value: Any, width: int = 60) -> str:
    """A value as a message shows it: its repr, cut short (a bad array may be huge)."""
    text = repr(value)
    return text if len(text) <= width else text[: width - 1] + "…"


def _check_array(value: Any, meta: dict[str, Any]) -> tuple[Any, ...] | None:
    shape, lo, hi = meta["shape"], meta["lo"], meta["hi"]
    if not isinstance(value, list | tuple):
        return None
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):  # ragged, not numbers, or an int beyond a float
        return None
    if arr.ndim != len(shape):
        return None
    if any(want not in (-1, got) for want, got in zip(shape, arr.shape, strict=True)):
        return None
    if arr.size == 0 or not np.all(np.isfinite(arr)) or (shape[0] == -1 and len(arr) > MAX_ROWS):
        return None
    if (lo is not None and np.any(arr < lo)) or (hi is not None and np.any(arr > hi)):
        return None
    return tuple(map(tuple, arr.tolist())) if arr.ndim == 2 else tuple(arr.tolist())


def _check_scalar(value: Any, typ: Any, meta: dict[str, Any]) -> Any:
    """The validated value, or raise ValueError."""
    if typ is bool:
        if not isinstance(value, bool):
            raise ValueError
        return value
    if typ is str:
        if not isinstance(value, str) or (meta["choices"] and value not in meta["choices"]):
            raise ValueError
        return value
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError
    if typ is int and not isinstance(value, int):
        raise ValueError
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError
    lo, hi = meta["lo"], meta["hi"]  # compared as given: an int of 400 digits is no float
    if lo is not None and (value < lo or (meta["lo_open"] and value == lo)):
        raise ValueError
    if hi is not None and value > hi:
        raise ValueError
    try:
        return typ(value)
    except OverflowError:  # an int beyond a float, in a field with no bound
        raise ValueError from None


def build_dataclass(cls: type, table: Any, where: str, source: str) -> Any:
    """Instantiate dataclass ``cls`` from a TOML table, checking every field. Every problem
    in the table is reported at once, one line each naming its key (one :class:`ScenarioError`
    whose message has a line per problem): a file is fixed in one round, not one per key."""
    problems: list[str] = []
    built = collect_dataclass(cls, table, where, source, problems)
    raise_problems(problems)
    return built


def raise_problems(problems: list[str]) -> None:
    """The problems found, as one :class:`ScenarioError` (a line each), if there are any."""
    if problems:
        raise ScenarioError("\n".join(problems))


def collect_dataclass(cls: type, table: Any, where: str, source: str, problems: list[str]) -> Any:
    """:func:`build_dataclass` adding its problems to ``problems``: the instance, or None if
    any field of it (or of a table within it) was wrong."""
    if not isinstance(table, dict):
        problems.append(f"{source}: {where}: expected a table ([{where}])")
        return None
    hints = {f.name: f for f in dataclasses.fields(cls) if f.init and f.name not in ("source", "faults")}
    known = ", ".join(hints)
    kind = "field" if where else "section"
    for name in sorted(set(table) - set(hints)):
        what = f"{where}.{name}" if where else name
        problems.append(f"{source}: {what}: unknown {kind} (expected one of {known})")
    before = len(problems)
    kwargs: dict[str, Any] = {}
    for name, f in hints.items():
        path = f"{where}.{name}" if where else name
        typ = _resolve(cls, name)
        if name not in table:
            has_default = f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
            if not has_default:
                problems.append(f"{source}: {path}: missing (expected {_describe(f, typ)})")
            continue
        value = table[name]
        if _stands_for_not_given(value, f.default):  # as a section's own asdict() writes it
            continue
        if dataclasses.is_dataclass(typ):
            kwargs[name] = collect_dataclass(typ, value, path, source, problems)
            continue
        try:
            kwargs[name] = _field_value(value, typ, dict(f.metadata))
        except ValueError as exc:
            problems.append(f"{source}: {path}: {exc}")
    return cls(**kwargs) if len(problems) == before and not set(table) - set(hints) else None


def _field_value(value: Any, typ: Any, meta: dict[str, Any]) -> Any:
    """A field's checked value, or ValueError saying what was expected."""
    if meta.get("lines"):
        if not (
            isinstance(value, list | tuple)
            and len(value) == meta["lines"]
            and all(isinstance(line, str) and len(line) <= MAX_LINE_CHARS for line in value)
        ):
            raise ValueError(f"expected an array of {meta['lines']} strings, got {shown(value)}")
        return tuple(value)
    if meta.get("shape"):
        checked = _check_array(value, meta)
        if checked is None:
            raise ValueError(f"expected {_expected(meta, typ)}, got {shown(value)}")
        problem = meta["check"](np.asarray(checked)) if meta.get("check") else None
        if problem:
            raise ValueError(problem)
        return checked
    try:
        return _check_scalar(value, typ, meta)
    except ValueError:
        raise ValueError(f"expected {_expected(meta, typ)}, got {shown(value)}") from None


def _stands_for_not_given(value: Any, default: Any) -> bool:
    """A NaN where the field's default is NaN (an element not given), or an empty array where
    its default is empty (no TLE)."""
    if isinstance(default, float) and math.isnan(default):
        return isinstance(value, float) and math.isnan(value)
    return default == () and isinstance(value, list | tuple) and len(value) == 0


def _describe(f: dataclasses.Field[Any], typ: Any) -> str:
    if dataclasses.is_dataclass(typ):
        return f"a table [{f.name}]"
    return _expected(dict(f.metadata), typ)


def _resolve(cls: type, name: str) -> Any:
    """A field's type: the class itself for ``X | None`` (an optional table), the origin of a
    generic (``tuple`` for ``tuple[float, ...]``)."""
    hint = typing.get_type_hints(cls)[name]
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if type(None) in typing.get_args(hint) and len(args) == 1:
        hint = args[0]
    origin = typing.get_origin(hint)
    return hint if origin is None else origin


def invertible_problem(mat: np.ndarray) -> str | None:
    """A calibration matrix must be invertible: the models use its inverse."""
    if not np.all(np.isfinite(mat)) or np.linalg.cond(mat) > 1e6:
        return "expected an invertible (well-conditioned) matrix"
    return None


def inertia_problem(inertia: np.ndarray) -> str | None:
    if not np.allclose(inertia, inertia.T, rtol=0, atol=1e-12 * np.abs(inertia).max()):
        return "expected a symmetric matrix"
    eig = np.linalg.eigvalsh(inertia)
    if eig[0] < MIN_MOMENT_KG_M2 or eig[0] + eig[1] < eig[2] * (1 - 1e-9):
        return (
            f"expected a positive-definite inertia (moments ≥ {MIN_MOMENT_KG_M2:g} kg m²) whose principal "
            f"moments satisfy the triangle inequality, got moments {[float(f'{m:.6g}') for m in eig]}"
        )
    return None


def check_invertible(mat: np.ndarray, path: str, source: str) -> None:
    problem = invertible_problem(mat)
    if problem:
        raise ScenarioError(f"{source}: {path}: {problem}")


def read_toml(path: str | Path, what: str = "scenario or filter file") -> dict[str, Any]:
    """A TOML file's document, or :class:`ScenarioError` naming the file and the problem. Read
    from a regular file only, and at most MAX_TOML_BYTES of it (a hostile or mistaken file,
    /dev/zero or a FIFO, must neither exhaust memory nor block)."""
    try:
        text = decode_utf8(read_bounded(path, what, MAX_TOML_BYTES), path)
    except HilError as exc:
        raise ScenarioError(str(exc)) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: invalid TOML: {exc}") from None
    except RecursionError:  # tomllib parses nested arrays and tables recursively
        raise ScenarioError(f"{path}: invalid TOML: arrays or tables nested too deeply") from None
