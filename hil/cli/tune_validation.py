"""``python -m hil.cli.tune_validation [OUT]`` (``make tune-validation``): truth-free tuning
against tuning with the truth on recordings the filter does not match (docs/tuning.md). A
report for developers, not a ``hil`` subcommand: it prints each scenario's row as JSON as it
is done, then the table."""

from __future__ import annotations

import json
import sys
from pathlib import Path


def format_table(rows: list[dict]) -> str:
    lines = [
        "| scenario | armse-tuned Qq, Qω | its ARMSE | nll-tuned Qq, Qω (truth unseen) | its ARMSE | ratio |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        a, n = r["armse_tuned"], r["nll_tuned"]
        lines.append(
            f"| {r['scenario']}: {r['description']} | {a['q_att_per_s']:.2e}, {a['q_rate_per_s']:.2e} | "
            f"{a['armse']:.4g} | {n['q_att_per_s']:.2e}, {n['q_rate_per_s']:.2e} | {n['armse']:.4g} | "
            f"{r['ratio']:.2f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from hil.app.tune_validation import validate  # in-function, for start-up time: it imports numba

    args = sys.argv[1:] if argv is None else argv
    out = Path(args[0]) if args else None  # default: runs/tune-validation, replaced whole
    rows = validate(out, on_row=lambda row: print(json.dumps(row), file=sys.stderr, flush=True))
    print(format_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
