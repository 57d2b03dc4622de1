"""What ``hil tune`` can tune: the filter file's noise densities and the boards' noise σ's,
each searched in log10 space inside a box, and how a point of that space becomes a filter.

A point is a tuple of log10 values, one per tuned parameter in the order the user chose
them; its values go to the filter file under their dotted paths (``noise.q_att_per_s``),
and to the compiled model as Q's diagonal or R's (estimator.tune_eval.model_at). Light to
import: the command line's help reads it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from hil.errors import HilError

if TYPE_CHECKING:  # not imported at run time: `hil tune --help` reads this table, and stays fast
    from hil.config.filter import FilterConfig

OBJECTIVES = ("armse", "nll", "nis")
METHODS = ("grid", "design", "nelder-mead", "manual")
DESIGNS = ("sobol", "lhs")


@dataclass(frozen=True)
class Parameter:
    name: str  # as --params names it
    key: str  # the filter file's dotted path
    symbol: str
    unit: str
    box_log10: tuple[float, float]  # where every method may look
    grid_half_decades: float  # the grid's half-width about its centre
    design_half_decades: float  # the design's half-width about the filter's own value
    state: str = ""  # the augmented state it drives ("" for the study's six)

    @property
    def section(self) -> str:
        return self.key.split(".")[0]

    @property
    def field(self) -> str:
        return self.key.split(".")[1]


# The design looks within two decades of the filter file's densities (a filter's author knows
# their order of magnitude) and a factor 3 of its σ's (a datasheet's, off by the bus's noise);
# Nelder–Mead then walks on anywhere in the box. The boxes: two decades beyond the study's grid for Q; for R from far below any MEMS board's
# noise to past the filter file's limits' reach (gyro σ ≤ 1 rad/s, field σ ≤ 100 µT).
PARAMETERS: dict[str, Parameter] = {
    p.name: p
    for p in (
        Parameter("qq", "noise.q_att_per_s", "Qq", "1/s", (-16.0, -4.0), 4.0, 2.0),
        Parameter("qw", "noise.q_rate_per_s", "Qω", "rad²/s³", (-16.0, -4.0), 4.0, 2.0),
        Parameter("qb", "noise.q_gyro_bias_per_s", "Qb", "rad²/s³", (-18.0, -6.0), 3.0, 2.0, "gyro_bias"),
        Parameter("qm", "noise.q_mag_offset_per_s", "Qm", "µT²/s", (-12.0, 0.0), 3.0, 2.0, "mag_offset"),
        Parameter("r_gyro", "gyro.noise_rad_s", "σ_gyro", "rad/s", (-5.0, -1.0), 1.0, 0.5),
        Parameter("r_mag", "mag.noise_ut", "σ_mag", "µT", (-2.0, 1.5), 1.0, 0.5),
    )
}
# The study's manual choice of Qq and Qω ("by the orders of magnitude of the sensor noise",
# MODEL.md), and the centre of its grid.
STUDY_MANUAL = {"qq": 1e-10, "qw": 1e-10}


def help_text() -> str:
    """The parameters and their boxes, for ``hil tune --help``."""
    return "; ".join(
        f"{p.name} = {p.key} ({p.unit}, 1e{p.box_log10[0]:+.0f}…1e{p.box_log10[1]:+.0f})"
        for p in PARAMETERS.values()
    )


def default_params(cfg: FilterConfig) -> tuple[Parameter, ...]:
    """qq, qw; qb and qm where the filter has those states; r_gyro and r_mag."""
    on = set(cfg.estimate.augmented)
    return tuple(p for p in PARAMETERS.values() if not p.state or p.state in on)


def parse_params(text: str | None, cfg: FilterConfig) -> tuple[Parameter, ...]:
    """``--params qq,qw,r_gyro``: the parameters in that order (None: :func:`default_params`)."""
    if text is None:
        return default_params(cfg)
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise HilError(f"--params {text!r}: expected names from {', '.join(PARAMETERS)}")
    for n in names:
        if n not in PARAMETERS:
            raise HilError(f"--params: {n!r} is not a parameter (expected {', '.join(PARAMETERS)})")
        state = PARAMETERS[n].state
        if state and state not in cfg.estimate.augmented:
            raise HilError(f"--params {n}: {cfg.source} has no {state} state ([estimate] {state} = true)")
    if len(set(names)) != len(names):
        raise HilError(f"--params {text!r}: a parameter named twice")
    return tuple(PARAMETERS[n] for n in names)


def filter_value(cfg: FilterConfig, p: Parameter) -> float:
    """The parameter's value in a filter (its file, or its scenario's boards for R)."""
    return float(getattr(getattr(cfg, p.section), p.field))


def start_point(cfg: FilterConfig, params: tuple[Parameter, ...]) -> tuple[float, ...]:
    """The filter's own values, log10, each brought inside its box."""
    return tuple(min(max(math.log10(filter_value(cfg, p)), p.box_log10[0]), p.box_log10[1]) for p in params)


def manual_point(cfg: FilterConfig, params: tuple[Parameter, ...]) -> tuple[float, ...]:
    """The study's manual Qq, Qω; the filter's own values for the rest."""
    own = start_point(cfg, params)
    return tuple(
        math.log10(STUDY_MANUAL[p.name]) if p.name in STUDY_MANUAL else v
        for p, v in zip(params, own, strict=True)
    )


def grid_ranges(cfg: FilterConfig, params: tuple[Parameter, ...]) -> tuple[tuple[float, float], ...]:
    """Each axis of the grid: centred on the study's manual point (Q of the study's states) or
    the filter's own value, inside the box."""
    out = []
    for p, c in zip(params, manual_point(cfg, params), strict=True):
        lo, hi = p.box_log10
        out.append((max(lo, c - p.grid_half_decades), min(hi, c + p.grid_half_decades)))
    return tuple(out)


def design_ranges(cfg: FilterConfig, params: tuple[Parameter, ...]) -> tuple[tuple[float, float], ...]:
    """Where the quasi-random design looks: about the filter's own values, inside the box."""
    out = []
    for p, c in zip(params, start_point(cfg, params), strict=True):
        lo, hi = p.box_log10
        out.append((max(lo, c - p.design_half_decades), min(hi, c + p.design_half_decades)))
    return tuple(out)


def inside_box(params: tuple[Parameter, ...], point: Sequence[float]) -> bool:
    return all(p.box_log10[0] <= v <= p.box_log10[1] for p, v in zip(params, point, strict=True))


def values_of(params: tuple[Parameter, ...], point: tuple[float, ...]) -> dict[str, float]:
    """The filter file's dotted paths and their values at a point."""
    return {p.key: 10.0 ** float(v) for p, v in zip(params, point, strict=True)}
