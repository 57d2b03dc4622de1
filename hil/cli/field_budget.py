"""``python -m hil.cli.field_budget``: the field model's share of the attitude error
(docs/models.md, "Field model budget"). A report for developers, not a ``hil`` subcommand: it
prints each model's row as JSON as it is done, then the table."""

from __future__ import annotations

import json
import math
import sys


def format_table(rows: list[dict]) -> str:
    lines = [
        "| field model in the filter | mean | 95th percentile | max | converged (< 2°) by | steps/s |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        conv = max(r["converged_s"])
        lines.append(
            f"| {r['field']} | {r['mean_deg']:.3f}° | {r['p95_deg']:.3f}° | {r['max_deg']:.3f}° | "
            f"{'never' if math.isnan(conv) else f'{conv:.0f} s'} | {r['steps_per_s']:,.0f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from hil.app.field_budget import field_budget  # in-function, for start-up time: it imports numba

    rows = field_budget(on_row=lambda row: print(json.dumps(row), file=sys.stderr, flush=True))
    print(format_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
