"""Optional numba compilation for the physics kernels.

The maths stays plain numpy so it reads (and tests) as ordinary Python; `jit`
compiles it with numba when available. Set ``HIL_NO_JIT=1`` to run everything
interpreted, e.g. to step through it in a debugger.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import TypeVar

F = TypeVar("F", bound=Callable[..., object])

JIT_ENABLED = not os.environ.get("HIL_NO_JIT")

if JIT_ENABLED:
    from numba import njit

    def jit(fn: F) -> F:
        """Compile ``fn`` in nopython mode, cached on disk so later runs pay no compile time."""
        return njit(cache=True)(fn)  # type: ignore[no-any-return]
else:

    def jit(fn: F) -> F:
        return fn
