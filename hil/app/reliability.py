"""The reliability run (``hil faults``): random frames through the decoder and the filter,
then each emulator fault against the clean run (:mod:`hil.app.robustness`), written to
faults.json."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

from hil.app.robustness import CaseResult, FuzzResult, GarbageResult, fault_table, fuzz
from hil.config.filter import FilterConfig
from hil.config.scenario import Scenario, with_overrides
from hil.io import jsonout
from hil.io.folders import output_folder, write_output

FUZZ_SECONDS_MAX = 600.0  # the random frames go among at most this much of the scenario's frames
DURATION_S = 900.0  # the fault table's runs, by default


@dataclass(frozen=True)
class Reliability:
    fuzz: FuzzResult
    faults: list[CaseResult]
    garbage: list[GarbageResult]
    window_s: tuple[float, float]
    duration_s: float
    path: Path  # faults.json

    @property
    def survived_fuzz(self) -> bool:
        """No crash, no non-finite estimate, a finite state at the end."""
        f = self.fuzz
        return f.crashes == 0 and f.non_finite_rows == 0 and f.state_finite

    @property
    def garbage_contained(self) -> bool:
        """No non-finite row and nothing out of the bus contract published, at any share."""
        return all(g.non_finite_rows == 0 and g.invalid_published == 0 for g in self.garbage)


def reliability(
    sc: Scenario,
    cfg: FilterConfig,
    *,
    random_frames: int = 1_000_000,
    window_s: tuple[float, float] = (300.0, 420.0),
    duration_s: float | None = None,
    out: Path | None = None,
    force: bool = False,
) -> Reliability:
    """``random_frames`` random frames among the first (up to 600) seconds of ``sc``, then the
    fault table over ``duration_s`` (default 900) with each fault in ``window_s``; faults.json
    goes into ``out`` (default a fresh ``runs/faults-<date>-<time>``; one not empty only with
    ``force``, hil.io.folders)."""
    default = Path("runs") / time.strftime("faults-%Y%m%d-%H%M%S")
    out = output_folder(out, default, ("faults.json",), force=force, inputs=(sc.source, cfg.source))
    duration = duration_s or DURATION_S
    fuzzed = with_overrides(sc, simulation={"duration_s": min(FUZZ_SECONDS_MAX, duration)})
    fz = fuzz(fuzzed, cfg, random_frames)
    start, end = window_s
    results, garbage = fault_table(sc, cfg, duration_s=duration, start_s=start, end_s=end)
    report = {
        "random_frames": dataclasses.asdict(fz),
        "faults": [dataclasses.asdict(r) for r in results],
        "garbage": [dataclasses.asdict(g) for g in garbage],
        "window_s": [start, end],
        "duration_s": duration,
    }
    path = out / "faults.json"
    write_output(path, jsonout.dumps(report) + "\n")
    return Reliability(fz, results, garbage, (start, end), duration, path)
