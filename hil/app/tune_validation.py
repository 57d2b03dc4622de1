"""Does truth-free tuning find a Q as good as tuning against the truth? (``make tune-validation``)

For each of three scenarios a capture and its truth are simulated. Q is tuned twice over
the same capture: against the truth (ARMSE, the study's criterion), and from the frames
alone (the innovations' NLL, the truth never read). The table compares the ARMSE each Q
achieves. The filter knows each scenario's nominal sensors, but two of the three truths
carry what a filter never knows exactly: the centre of pressure where the CubeSat
specification allows it (2 cm, 1 cm, 6 cm from the centre of mass, not the nominal
2, 1, 20 mm), and J2 in the orbit the filter takes as Keplerian.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from pathlib import Path

from estimator import tune
from hil.config.filter import filter_for_scenario
from hil.config.scenario import Scenario, load_scenario, with_overrides
from hil.icd.codec import Codec
from hil.io import jsonout
from hil.io.bus import SafeWriter
from hil.io.folders import output_folder, write_output
from hil.io.truth_file import TruthWriter, truth_metadata, truth_paths
from hil.resources import SEED_SCENARIO
from sim_bus.emulator import Emulator

COP_ACTUAL_M = (0.02, -0.01, 0.06)
VALIDATION_WRITES = ("*.log", "*.truth.csv", "*.truth.json", "*.nominal.toml", "tune-validation.json")


def scenarios() -> list[tuple[str, str, Scenario, Scenario]]:
    """(name, description, what the filter is told, the truth)."""
    seed = load_scenario(SEED_SCENARIO)
    period = seed.orbit.period_s
    noisy = with_overrides(
        seed,
        simulation={"duration_s": period, "seed": 21},
        gyro={"rate_hz": 5.0, "noise_rad_s": 3 * seed.gyro.noise_rad_s},
        mag={"rate_hz": 5.0, "noise_ut": 2 * seed.mag.noise_ut, "phase_s": 0.1},
    )
    fast = with_overrides(
        seed,
        simulation={"duration_s": 0.3 * period, "seed": 22},
        gyro={"rate_hz": 50.0, "noise_rad_s": 0.5 * seed.gyro.noise_rad_s},
        mag={"rate_hz": 50.0, "noise_ut": 0.5 * seed.mag.noise_ut, "phase_s": 0.01},
    )
    return [
        (
            "seed",
            "the study's: 10 Hz, σ_ω 1.85 mrad/s, σ_B 0.88 µT; the filter's model exact",
            with_overrides(seed, simulation={"duration_s": period, "seed": 20}),
            with_overrides(seed, simulation={"duration_s": period, "seed": 20}),
        ),
        (
            "noisy-slow",
            "5 Hz, σ_ω ×3, σ_B ×2; centre of pressure off",
            noisy,
            with_overrides(noisy, aero={"cop_offset_b_m": COP_ACTUAL_M}),
        ),
        (
            "fast-quiet",
            "50 Hz, σ_ω and σ_B ×½, 0.3 orbit; centre of pressure off, J2",
            fast,
            with_overrides(fast, aero={"cop_offset_b_m": COP_ACTUAL_M}, orbit={"j2": True}),
        ),
    ]


def write_scenario(sc: Scenario, path: Path) -> Path:
    data = {k: v for k, v in dataclasses.asdict(sc).items() if k != "source"}
    write_output(path, "\n".join(tune.toml_sections(data)) + "\n")
    return path


def simulate(sc: Scenario, capture: Path) -> None:
    with (
        TruthWriter(truth_paths(capture)[0], truth_metadata(sc)) as truth_writer,
        SafeWriter(capture) as writer,
    ):
        for _, msgs in Emulator(sc, Codec.load(), truth_writer=truth_writer).frames(
            sc.simulation.duration_s, 1e9
        ):
            for m in msgs:
                writer.on_message_received(m)


def tuned(objective: tune.Objective, grid_points: int, max_evals: int) -> tune.MethodResult:
    """The grid, then Nelder–Mead from its best point (``hil tune``'s sequence): Nelder–Mead's result."""
    results = tune.tune_sequence(objective, ("grid", "nelder-mead"), grid_points, max_evals)
    return next(r for r in results if r.method == "nelder-mead")


def validate(
    out: Path | None = None,
    grid_points: int = 7,
    max_evals: int = 25,
    on_row: Callable[[dict], None] | None = None,
) -> list[dict]:
    """Each scenario simulated, tuned with the truth (ARMSE) and without it (nll), the nll
    result judged by the truth; the rows, also written to ``out``/tune-validation.json (new or
    empty; default ``runs/tune-validation``, replaced whole, hil.io.folders)."""
    out = output_folder(out, Path("runs/tune-validation"), VALIDATION_WRITES, replace_default=True)
    rows = []
    for name, description, nominal, truth in scenarios():
        started = time.monotonic()
        capture = out / f"{name}.log"
        simulate(truth, capture)
        cfg = filter_for_scenario(write_scenario(nominal, out / f"{name}.nominal.toml"))
        with_truth = tune.load_recording(capture, truth_paths(capture)[0])
        hidden = dataclasses.replace(with_truth, truth=None)  # what the nll tuner sees
        by_armse = tuned(tune.Objective([with_truth], cfg, "armse"), grid_points, max_evals).best
        by_nll = tuned(tune.Objective([hidden], cfg, "nll"), grid_points, max_evals).best
        # The ARMSE the nll-tuned Q achieves, measured with the truth afterwards.
        judged = tune.Objective([with_truth], cfg, "armse").evaluation(
            (math.log10(by_nll.q_att_per_s), math.log10(by_nll.q_rate_per_s))
        )
        row = {
            "scenario": name,
            "description": description,
            "armse_tuned": {
                "q_att_per_s": by_armse.q_att_per_s,
                "q_rate_per_s": by_armse.q_rate_per_s,
                "armse": by_armse.armse,
            },
            "nll_tuned": {
                "q_att_per_s": by_nll.q_att_per_s,
                "q_rate_per_s": by_nll.q_rate_per_s,
                "armse": judged.armse,
                "nll": by_nll.nll,
            },
            "ratio": judged.armse / by_armse.armse,
            "wall_time_s": round(time.monotonic() - started, 1),
        }
        rows.append(row)
        if on_row is not None:
            on_row(row)
    write_output(out / "tune-validation.json", jsonout.dumps(rows) + "\n")
    return rows
