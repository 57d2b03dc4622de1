"""Named layouts of flat arrays: consecutive fields of given sizes, by name.

Compiled code keeps its state in flat float arrays (numba passes them without boxing), so each
array's layout is a set of offsets. :func:`offsets` generates them from ordered (name, size)
pairs into a named tuple of integers, which numba reads as compile-time constants
(``state[STATE.t_s]``); :func:`slices` gives each field's slice, and :func:`flat_array` builds
an array from every field by name, checking each size.
"""

from __future__ import annotations

from collections import namedtuple
from typing import Any

import numpy as np


def offsets(type_name: str, **sizes: int) -> tuple[Any, int]:
    """Offsets of consecutive fields of the given sizes, as a named tuple, and the total size."""
    starts, at = [], 0
    for size in sizes.values():
        starts.append(at)
        at += size
    cls = namedtuple(type_name, tuple(sizes))
    cls.sizes = tuple(sizes.values())  # for slices() and flat_array()
    return cls(*starts), at


def slices(layout: Any) -> Any:
    """Each field's slice of a layout from :func:`offsets`: ``x[slices(X).rate]``."""
    sizes = type(layout).sizes
    return type(layout)(*(slice(start, start + n) for start, n in zip(layout, sizes, strict=True)))


def flat_array(layout: Any, **values: float | tuple[float, ...] | np.ndarray) -> np.ndarray:
    """A flat array from every field of ``layout`` (from :func:`offsets`), by name."""
    missing = set(layout._fields) ^ set(values)
    if missing:
        raise TypeError(
            f"flat_array: expected exactly the fields of {type(layout).__name__}, not {sorted(missing)}"
        )
    parts = [np.atleast_1d(np.asarray(values[name], dtype=float)) for name in layout._fields]
    for name, part, size in zip(layout._fields, parts, type(layout).sizes, strict=True):
        if part.size != size:
            raise ValueError(f"flat_array: {name} has {part.size} values, the layout {size}")
    return np.concatenate(parts)
