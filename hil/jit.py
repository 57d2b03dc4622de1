"""Optional numba compilation for the physics and filter kernels.

The maths stays plain numpy so it reads (and tests) as ordinary Python; `jit`
compiles it with numba when available. Set ``HIL_NO_JIT=1`` to run everything
interpreted, e.g. to step through it in a debugger.

Compiled code is cached on disk so a second run pays no compile time. numba keys
a function's cache on its own file only, so a kernel that calls a changed
function in another file would load a stale copy; the cache therefore lives in a
folder named by a hash of every source file of the project (``.cache/numba/<hash>``).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

F = TypeVar("F", bound=Callable[..., object])

JIT_ENABLED = not os.environ.get("HIL_NO_JIT")
_ROOT = Path(__file__).resolve().parents[1]


def _source_hash() -> str:
    digest = hashlib.sha256()
    for package in ("hil", "estimator", "sim_bus"):
        for path in sorted((_ROOT / package).rglob("*.py")):
            digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _cache_dir() -> str:
    base = _ROOT / ".cache" / "numba"
    here = base / _source_hash()
    if not here.exists() and base.exists():  # drop the caches of older sources
        import shutil

        for old in base.iterdir():
            shutil.rmtree(old, ignore_errors=True)
    return str(here)


if JIT_ENABLED:
    if "NUMBA_CACHE_DIR" not in os.environ:  # set once; child processes inherit it
        os.environ["NUMBA_CACHE_DIR"] = _cache_dir()
    from numba import njit

    # error_model="numpy": a float division by zero gives inf or NaN as numpy does, where
    # numba's default raises ZeroDivisionError, which inside the service's per-frame loop
    # would take the service down on one degenerate state; the loop checks for non-finite
    # states instead and resets the filter.
    _OPTIONS = {"cache": True, "error_model": "numpy"}

    def jit(fn: F) -> F:
        """Compile ``fn`` in nopython mode, cached on disk."""
        return njit(**_OPTIONS)(fn)  # type: ignore[no-any-return]

    def inline(fn: F) -> F:
        """:func:`jit`, and inlined into compiled callers at numba's IR level. For the small
        pieces of the per-frame path: a call that passes arrays, or takes a view, costs
        ~20 ns of reference counting unless numba can see through it; inlined, those pairs
        are pruned (a 6×6 product on views went from 90 to 45 ns)."""
        return njit(inline="always", **_OPTIONS)(fn)  # type: ignore[no-any-return]
else:

    def jit(fn: F) -> F:
        return fn

    inline = jit
