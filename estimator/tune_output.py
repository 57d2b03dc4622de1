"""The filter file a tuning writes: the filter it started from with the tuned values put in
under their dotted paths, in TOML."""

from __future__ import annotations

import math
from pathlib import Path


def _not_given(v: object) -> bool:
    """The values a section's dataclass holds for "not given" (a Kepler element with a TLE)."""
    return (isinstance(v, float) and math.isnan(v)) or v == ()


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def filter_toml(
    base: dict[str, object],
    base_dir: Path,
    values: dict[str, float],
    comment: str,
    profile: Path | None = None,
) -> str:
    """A filter file: ``base`` (a filter file as read) with ``values`` (dotted paths such as
    ``noise.q_att_per_s`` or ``gyro.noise_rad_s``) put in, the rest of it kept, its scenario and
    bus profile paths made absolute so the file can live anywhere; ``profile``: the bus profile
    the captures were read with, if it was not the file's own."""
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in base.items()}
    model = data.setdefault("model", {})
    assert isinstance(model, dict)
    if model.get("scenario"):
        model["scenario"] = str((base_dir / str(model["scenario"])).resolve())
    service = data.get("service")
    if profile is not None or (isinstance(service, dict) and service.get("profile")):
        service = dict(service) if isinstance(service, dict) else {}
        service["profile"] = str(
            profile.resolve() if profile is not None else (base_dir / service["profile"]).resolve()
        )
        data["service"] = service
    for key, value in values.items():
        section, name = key.split(".")
        table = data.get(section)
        data[section] = {**(table if isinstance(table, dict) else {}), name: float(value)}
    return "\n".join([f"# {line}" for line in comment.splitlines()] + toml_sections(data)) + "\n"


def toml_sections(data: dict[str, object]) -> list[str]:
    """The lines of a TOML file of sections of values (a filter file, a scenario)."""
    lines: list[str] = []
    for section, body in data.items():
        if isinstance(body, dict):
            given = {k: v for k, v in body.items() if not _not_given(v)}
            lines += ["", f"[{section}]"] + [f"{k} = {_toml_value(v)}" for k, v in given.items()]
    return lines
