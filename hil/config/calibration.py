"""Board-calibration files: what a ground team measured of its boards and orbit, turned into
the sections of a filter file (``hil filter new``; docs/filters.md has every key).

A calibration file is JSON or TOML. Its keys are those of the independent simulator's files
(tests/data/foreign/): each may be at the top level or in a ``scenario`` table, where that
simulator puts the body and orbit (the same key in both must agree).

    A               3×3  gyro misalignment:  ω_gyro = A⁻¹ ω_B + α (T − T_ref) + …
    alpha_per_degC  3    the gyro's drift, rad/s per °C, linear about T_ref_C (°C)
    M, x0           3×3, 3  magnetometer:  m = M⁻¹ B_B + x0 + …, x0 in tesla
    sg, sm               the noise: rad/s, tesla
    gyro_hz, mag_hz      the boards' sample rates (optional)
    I                    kg m²: the principal moments (3) or the inertia (3×3)
    tle1, tle2, epoch    a TLE and the UTC epoch (ISO 8601) of mission time 0, or
    a, e, i, raan, argp, nu  Kepler elements (m, and degrees), with an optional epoch
    field                optional: a filter file's [field] table (default: the IGRF-14 with a
                         TLE; the filter's axial dipole with Kepler elements)

A and M are in the boards' own axes, after a bus profile's ``axes``. Other keys are listed
as ignored, never an error: such files carry notes of their own.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from hil.config.filter import Estimate
from hil.config.schema import MAX_TOML_BYTES, raise_problems, read_toml
from hil.errors import HilError, ScenarioError
from hil.io.textio import decode_utf8, read_bounded

KEPLER_KEYS = {"a": "semi_major_axis_km", "e": "eccentricity", "i": "inclination_deg",
               "raan": "raan_deg", "argp": "arg_perigee_deg", "nu": "true_anomaly_deg"}  # fmt: skip
USED = {"A", "alpha_per_degC", "T_ref_C", "M", "x0", "sg", "sm", "gyro_hz", "mag_hz", "I",
        "tle1", "tle2", "epoch", "field", *KEPLER_KEYS}  # fmt: skip
T_TO_UT = 1e6
STATES = tuple(f.name for f in dataclasses.fields(Estimate))  # the filter's [estimate] keys


def read_calibration(path: str | Path) -> dict[str, Any]:
    """A calibration file's document (``.toml`` as TOML, anything else as JSON), or one line
    naming the file and what is wrong with it."""
    path = Path(path)
    if path.suffix.lower() == ".toml":
        return read_toml(path, "calibration file")
    try:
        text = decode_utf8(read_bounded(path, "calibration file", MAX_TOML_BYTES), path)
    except HilError as exc:
        raise ScenarioError(str(exc)) from None
    try:
        doc = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        where = f" at line {exc.lineno}" if isinstance(exc, json.JSONDecodeError) else ""
        raise ScenarioError(
            f"{path}: not a JSON calibration file{where} (a .toml file is read as TOML)"
        ) from None
    if not isinstance(doc, dict):
        raise ScenarioError(f"{path}: expected a JSON object of calibration keys, got {type(doc).__name__}")
    return doc


def flat_keys(doc: dict[str, Any], source: str, problems: list[str]) -> dict[str, Any]:
    """The calibration's keys, from the top level and its ``scenario`` table."""
    inner = doc.get("scenario", {})
    if not isinstance(inner, dict):
        problems.append(f"{source}: scenario: expected a table of keys")
        inner = {}
    keys = {k: v for k, v in doc.items() if k != "scenario"}
    for k, v in inner.items():
        if k in keys and keys[k] != v:
            problems.append(f"{source}: {k}: given twice, differently (top level and scenario.{k})")
        keys.setdefault(k, v)
    return keys


def _array(keys: dict[str, Any], name: str, shape: tuple[int, ...], source: str, problems: list[str]) -> Any:
    value = keys.get(name)
    if value is None:
        problems.append(f"{source}: {name}: missing (expected {_what(shape)})")
        return None
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        arr = None
    if arr is None or arr.shape != shape or not np.all(np.isfinite(arr)):
        problems.append(f"{source}: {name}: expected {_what(shape)}, got {str(value)[:60]}")
        return None
    return arr


def _what(shape: tuple[int, ...]) -> str:
    if shape == ():
        return "a number"
    return "an array of " + "×".join(map(str, shape)) + " numbers"


def _inertia(keys: dict[str, Any], source: str, problems: list[str]) -> Any:
    given = keys.get("I")
    shape = (
        (3,)
        if isinstance(given, list | tuple) and len(given) == 3 and not isinstance(given[0], list | tuple)
        else (3, 3)
    )
    if given is None:
        problems.append(f"{source}: I: missing (the principal moments, 3 numbers, or the 3×3 inertia, kg m²)")
        return None
    arr = _array(keys, "I", shape, source, problems)
    return None if arr is None else (np.diag(arr) if arr.ndim == 1 else arr)


def _orbit(keys: dict[str, Any], source: str, problems: list[str]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The [orbit] table and the [model] keys it brings (the epoch, the ORB rate)."""
    model: dict[str, Any] = {}
    epoch = keys.get("epoch")
    if epoch is not None:
        if isinstance(epoch, str):
            model["epoch_utc"] = epoch
        else:
            problems.append(f"{source}: epoch: expected an ISO 8601 UTC time (a string), got {epoch!r}")
    if "tle1" in keys or "tle2" in keys:
        lines = [keys.get("tle1"), keys.get("tle2")]
        if not all(isinstance(line, str) for line in lines):
            problems.append(f"{source}: tle1, tle2: expected the two lines of a TLE (strings)")
        if epoch is None:
            problems.append(f"{source}: epoch: missing (a TLE needs the UTC epoch of mission time 0)")
        return {"tle": lines, "j2": False}, {**model, "circular_orbit": False}
    orbit: dict[str, Any] = {"j2": False}
    if not any(k in keys for k in KEPLER_KEYS):
        problems.append(
            f"{source}: orbit: missing (tle1, tle2 and epoch; or Kepler elements {', '.join(KEPLER_KEYS)})"
        )
        return orbit, model
    for key, name in KEPLER_KEYS.items():
        arr = _array(keys, key, (), source, problems)
        if arr is not None:
            orbit[name] = float(arr) / (1e3 if key == "a" else 1.0)
    # MODEL.md's study: the circular ORB rate ω0 = sqrt(μ/a³), as such simulators integrate it.
    return orbit, {**model, "circular_orbit": True}


def calibration_sections(doc: dict[str, Any], source: str) -> tuple[dict[str, Any], list[str]]:
    """A calibration document as a filter file's model sections (model, orbit, field, torques,
    spacecraft, gyro, mag), and the keys it ignored. Every problem at once, a line each."""
    problems: list[str] = []
    keys = flat_keys(doc, source, problems)
    orbit, model = _orbit(keys, source, problems)
    field = keys.get("field", {"model": "igrf", "degree": 13} if "tle" in orbit else {})
    if not isinstance(field, dict):
        problems.append(f"{source}: field: expected a table of a filter file's [field] keys")
    a, m = _array(keys, "A", (3, 3), source, problems), _array(keys, "M", (3, 3), source, problems)
    alpha = _array(keys, "alpha_per_degC", (3,), source, problems)
    x0 = _array(keys, "x0", (3,), source, problems)
    t_ref, sg, sm = (_array(keys, k, (), source, problems) for k in ("T_ref_C", "sg", "sm"))
    inertia = _inertia(keys, source, problems)
    rates = {k: _array(keys, k, (), source, problems) for k in ("gyro_hz", "mag_hz") if k in keys}
    raise_problems(problems)
    assert a is not None and m is not None and alpha is not None and x0 is not None and inertia is not None
    gyro: dict[str, Any] = {
        "misalignment": a.tolist(),
        "alpha_ref_temp_degc": float(t_ref),
        # Linear about T_ref; the filter's α(T) is a polynomial in (T − T_ref) whose constant row
        # is zero (the bias at T_ref is the calibration's, or the filter's b_g state).
        "alpha_coeffs_rad_s": [[0.0, 0.0, 0.0], alpha.tolist()],
        "noise_rad_s": float(sg),
    }
    mag: dict[str, Any] = {
        "calibration": m.tolist(),
        "offset_ut": (x0 * T_TO_UT).tolist(),
        "noise_ut": float(sm) * T_TO_UT,
    }
    if "gyro_hz" in rates:
        gyro["rate_hz"] = float(rates["gyro_hz"])
    if "mag_hz" in rates:
        mag["rate_hz"] = float(rates["mag_hz"])
    sections = {
        "model": model,
        "orbit": orbit,
        "field": field,
        "torques": {"gravity_gradient": True, "aerodynamic": False},  # no drag model in such a file
        "spacecraft": {"inertia_kg_m2": inertia.tolist()},
        "gyro": gyro,
        "mag": mag,
    }
    return sections, sorted(set(keys) - USED)


def filter_document(
    sections: dict[str, Any],
    base: dict[str, Any],
    states: tuple[str, ...],
    rates_hz: dict[str, float] | None = None,
) -> dict[str, Any]:
    """A filter file's document: the model ``sections`` of a calibration, the states ``states``
    (of STATES) and, from ``base`` (a filter file as read), its noise, start, service and
    step; ``rates_hz`` (gyro, mag) in place of the calibration's rates."""
    doc: dict[str, Any] = {k: dict(v) for k, v in sections.items()}
    base_model = base.get("model", {}) if isinstance(base.get("model"), dict) else {}
    if "max_step_s" in base_model:
        doc["model"]["max_step_s"] = base_model["max_step_s"]
    doc["estimate"] = {name: name in states for name in STATES}
    for name in ("noise", "init", "service"):
        if isinstance(base.get(name), dict):
            doc[name] = {k: v for k, v in base[name].items() if k != "profile"}
    for board, hz in (rates_hz or {}).items():
        if math.isfinite(hz) and hz > 0:
            doc[board]["rate_hz"] = float(hz)
    return doc
