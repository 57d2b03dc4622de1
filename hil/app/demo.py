"""The demo (``hil demo``): a scenario's run, emulator and estimator together on python-can's
in-process virtual bus (:func:`hil.app.pipeline.run_in_process`), and its summary."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from estimator.summary_figure import write_summary_png
from estimator.verdict import Verdict, verdict_for
from hil.app.pipeline import RUN_WRITES, run_in_process, warm_start_from_truth, write_summary
from hil.app.shutdown import StopRequested
from hil.config.filter import FilterConfig
from hil.config.scenario import Scenario
from hil.io.folders import output_folder


@dataclass(frozen=True)
class Demo:
    summary: dict[str, Any]  # as in the run folder's summary.json
    folder: Path
    mission_time_s: float  # how far the run got (all of it unless stopped)
    stopped_by: str | None  # the signal that ended the run early (SIGINT, SIGTERM), if one did
    verdict: Verdict  # whether the estimates can be trusted, from the frames alone


def demo(
    sc: Scenario,
    cfg: FilterConfig,
    *,
    out: Path | None = None,
    force: bool = False,
    warm_start: bool = False,
    rerun: bool = True,
    on_progress: Callable[[float], None] | None = None,
) -> Demo:
    """Run ``sc`` in process into the run folder ``out`` (default a fresh
    ``runs/demo-<date>-<time>``; an ``out`` not empty only with ``force``, hil.io.folders)
    and write its summary (summary.json, summary.png). ``warm_start``: the filter starts 10° and 0.05 deg/s from the truth
    instead of from the measurements; ``rerun``: write run.rrd. A signal stops the run at an
    instant with every file complete."""
    default = Path("runs") / time.strftime("demo-%Y%m%d-%H%M%S")
    out = output_folder(out, default, RUN_WRITES, force=force, inputs=(sc.source, cfg.source))
    warm = warm_start_from_truth(sc) if warm_start else None
    with StopRequested() as stop:
        result = run_in_process(
            sc,
            cfg,
            out,
            warm_start=warm,
            rerun_target="file" if rerun else None,
            should_stop=stop,
            on_progress=on_progress,
        )
    stats = result.node_stats
    verdict = verdict_for(result.rows, stats.get("estimator", {}), cfg, stats.get("accepted_by_record", {}))  # type: ignore[arg-type]
    result.extra["verdict"] = verdict.as_dict()
    summary = write_summary(result, sc, cfg, "warm" if warm else "cold")
    title = f"hil demo {Path(sc.source).name} ({Path(cfg.source).name}, {'warm' if warm else 'cold'} start)"
    write_summary_png(out / "summary.png", result.rows, result.truth, title)
    stopped = stop.signal_name if stop.requested else None
    return Demo(summary, out, result.emulation.mission_time_s, stopped, verdict)
