"""JSON that strict parsers accept: NaN and infinities (a metric that never converged) as null."""

from __future__ import annotations

import json
import math
from typing import Any


def _clean(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if hasattr(value, "item") and callable(value.item):  # numpy scalars
        return _clean(value.item())
    return value


def dumps(value: Any, indent: int | None = 2) -> str:
    """``indent=None``: one line (JSON Lines)."""
    return json.dumps(_clean(value), indent=indent, allow_nan=False, default=str)
