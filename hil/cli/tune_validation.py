"""``python -m hil.cli.tune_validation [OUT]`` (``make tune-validation``): truth-free tuning
against tuning with the truth on recordings the filter does not match (docs/tuning.md). A
report for developers, not a ``hil`` subcommand: it prints each scenario's row as JSON as it
is done, then the table; exit 1 if a scenario misses a target."""

from __future__ import annotations

import json
import sys
from pathlib import Path


def format_table(rows: list[dict]) -> str:
    """The σ's the nll finds against the boards' true ones, and the ARMSE of each tuning."""
    lines = [
        "| scenario | true σ_gyro, rad/s | nll-tuned (error) | true σ_mag, µT | nll-tuned (error) "
        "| armse-tuned ARMSE | nll-tuned ARMSE (truth unseen) | ratio | passed |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        t, n, e = r["true_sigma"], r["nll_tuned"], r["sigma_error"]
        g, m = "gyro.noise_rad_s", "mag.noise_ut"
        lines.append(
            f"| {r['scenario']}: {r['description']} | {t[g]:.3e} | {n[g]:.3e} ({100 * e[g]:+.1f} %) | "
            f"{t[m]:.3f} | {n[m]:.3f} ({100 * e[m]:+.1f} %) | {r['armse_tuned']['armse']:.4g} | "
            f"{n['armse']:.4g} | {r['ratio']:.2f} | {'yes' if r['passed'] else 'no'} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from hil.app.tune_validation import validate  # in-function, for start-up time: it imports numba

    args = sys.argv[1:] if argv is None else argv
    out = Path(args[0]) if args else None  # default: runs/tune-validation (or -2, -3, … if taken)
    rows = validate(out, on_row=lambda row: print(json.dumps(row), file=sys.stderr, flush=True))
    print(format_table(rows))
    return 0 if all(r["passed"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
