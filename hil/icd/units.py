"""The units a bus profile may name, as the factor (and offset) into the record's unit:
rad/s for a gyro, µT for a magnetometer, °C for a temperature, s for a clock."""

from __future__ import annotations

import math

# quantity: {unit: (scale, offset)} with value_in_record_unit = value · scale + offset
UNITS: dict[str, dict[str, tuple[float, float]]] = {
    "rate": {
        "rad/s": (1.0, 0.0),
        "deg/s": (math.pi / 180.0, 0.0),
        "mrad/s": (1e-3, 0.0),
        "mdps": (math.pi / 180.0 * 1e-3, 0.0),
    },
    "field": {
        "T": (1e6, 0.0),
        "mT": (1e3, 0.0),
        "uT": (1.0, 0.0),
        "nT": (1e-3, 0.0),
        "G": (100.0, 0.0),
        "mG": (0.1, 0.0),
    },
    "temperature": {"degC": (1.0, 0.0), "K": (1.0, -273.15)},
    "time": {"s": (1.0, 0.0), "ms": (1e-3, 0.0), "us": (1e-6, 0.0)},
    "angle": {"deg": (1.0, 0.0), "rad": (180.0 / math.pi, 0.0), "mrad": (0.18 / math.pi, 0.0)},
    "none": {"1": (1.0, 0.0)},
}
UNIT_ALIASES = {"µT": "uT", "μT": "uT", "°C": "degC", "C": "degC", "µs": "us", "μs": "us", "dps": "deg/s"}


def unit_factor(quantity: str, unit: str) -> tuple[float, float] | None:
    """(scale, offset) of ``unit`` into the record's unit of ``quantity``, None if unknown."""
    return UNITS[quantity].get(UNIT_ALIASES.get(unit, unit))


def unit_names(quantity: str) -> str:
    return " ".join(UNITS[quantity])
