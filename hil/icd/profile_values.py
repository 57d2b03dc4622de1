"""The values of a bus profile's TOML, checked one key at a time: each error is one line
naming the file, the key and the value (hil.icd.profile builds on these)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from hil.errors import ProfileError
from hil.icd.layouts import Axes
from hil.icd.units import unit_factor, unit_names

ORTHOGONAL_TOL = 1e-6
QUANTITY_NAMES = {
    "rate": "angular rate",
    "field": "magnetic field",
    "temperature": "temperature",
    "time": "time",
    "angle": "angle",
}


class ProfileValues:
    """Checks of a profile's keys and values; ``notes`` collects what is accepted but worth
    saying (a reflection in ``axes``)."""

    path: Path
    notes: list[str]

    def fail(self, key: str, message: str) -> ProfileError:
        return ProfileError(f"{self.path}: {key}: {message}")

    def _keys(self, table: dict[str, Any], allowed: set[str], where: str) -> None:
        for k in table:
            if k not in allowed:
                at = f"{where}.{k}" if where else k
                raise self.fail(at, f"unknown key (expected one of {', '.join(sorted(allowed))})")

    def _table(self, table: dict[str, Any], name: str, key: str) -> dict[str, Any]:
        if name not in table:
            raise self.fail(key, "missing")
        sub = table[name]
        if not isinstance(sub, dict):
            raise self.fail(key, f"expected a table ([{key}]), not {sub!r}")
        return sub

    def _str(self, table: dict[str, Any], name: str, key: str) -> str:
        value = table.get(name)
        if not isinstance(value, str) or not value:
            raise self.fail(key, "missing" if value is None else f"{value!r}: expected a name")
        return value

    def _number(self, table: dict[str, Any], name: str, key: str, default: float) -> float:
        value = table.get(name, default)
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not math.isfinite(value)
            or (value == 0 and name == "scale")
        ):
            raise self.fail(
                key, f"{value!r}: expected a finite number" + (", not 0" if name == "scale" else "")
            )
        return float(value)

    def _unit(
        self, table: dict[str, Any], key: str, quantity: str, name: str = "unit", default: str | None = None
    ) -> tuple[float, float]:
        unit = table.get(name, default)
        if unit is None:
            raise self.fail(f"{key}.{name}", f"missing (one of {unit_names(quantity)})")
        factor = unit_factor(quantity, unit) if isinstance(unit, str) else None
        if factor is None:
            raise self.fail(
                f"{key}.{name}",
                f"{unit!r} is not a unit of {QUANTITY_NAMES[quantity]} (expected one of {unit_names(quantity)})",
            )
        return factor

    def _axes(self, value: Any, key: str) -> Axes:
        try:
            a = np.array(value, dtype=float)
        except (TypeError, ValueError):
            a = np.zeros(0)
        if a.shape != (3, 3) or not np.isfinite(a).all():
            raise self.fail(key, f"{value!r}: expected three rows of three numbers")
        if np.abs(a @ a.T - np.eye(3)).max() > ORTHOGONAL_TOL:
            raise self.fail(
                key, f"{value!r}: not a rotation or permutation (axes · axesᵀ ≠ I within {ORTHOGONAL_TOL:g})"
            )
        if np.linalg.det(a) < 0:
            self.notes.append(f"{self.path.name}: {key} is a reflection (det −1): a left-handed board frame")
        return tuple(tuple(float(x) for x in row) for row in a)  # type: ignore[return-value]
