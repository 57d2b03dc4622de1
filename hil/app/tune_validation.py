"""Does truth-free tuning find the boards' noise and a filter as good as tuning against the
truth, on recordings the filter does not match? (``make tune-validation``)

For each scenario, captures and their truth are simulated with boards whose noise is twice
the filter file's nominal σ's and whose calibration misses a gyro bias and a hard iron (the
accuracy's residuals regime, hil.app.accuracy). filters/flight.toml, on the scenario's
nominal model and σ's, is tuned over the same captures twice, in every parameter it has
(Qq, Qω, Qb, Qm, σ_gyro, σ_mag): against the truth (ARMSE after the burn-in) and from the
frames alone (the innovations' NLL, the truth never read). The table gives the σ's the NLL
finds against the boards' true ones, and the ARMSE each tuning achieves.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path

from estimator import tune, tune_eval
from estimator.tune_output import toml_sections
from estimator.tune_params import default_params
from hil.app.accuracy import residuals_of
from hil.app.workers import Workers
from hil.config.filter import load_filter
from hil.config.scenario import Scenario, load_scenario, with_overrides
from hil.icd.profile import icd_codec
from hil.io import jsonout
from hil.io.bus import SafeWriter
from hil.io.folders import output_folder, write_output
from hil.io.truth_file import TruthWriter, truth_metadata, truth_paths
from hil.resources import FLIGHT_FILTER, SEED_SCENARIO
from sim_bus.emulator import Emulator

COP_ACTUAL_M = (0.02, -0.01, 0.06)
NOISE_FACTOR = 2.0  # the boards' true σ over the filter file's nominal
SIGMA_TOLERANCE = 0.10  # the nll-tuned σ's within 10 % of the truth
ARMSE_RATIO_TARGET = 1.2  # the nll-tuned ARMSE within 1.2× of the armse-tuned
BURN_IN_S = 600.0  # a cold start with a bank of 12 and two residuals to learn: converged by then
VALIDATION_WRITES = ("*.log", "*.truth.csv", "*.truth.json", "*.nominal.toml", "tune-validation.json")


@dataclasses.dataclass(frozen=True)
class Case:
    name: str
    description: str
    nominal: Scenario  # what the filter is told
    truths: tuple[Scenario, ...]  # one per capture: the boards and world as they are


def _truth_of(nominal: Scenario, seed: int, **world: dict) -> Scenario:
    """The nominal scenario with this seed, the boards' noise NOISE_FACTOR× the nominal, the
    residuals regime's bias and hard iron, and ``world``'s changes."""
    g, m = nominal.gyro, nominal.mag
    return with_overrides(
        nominal,
        simulation={"seed": seed},
        gyro={"noise_rad_s": NOISE_FACTOR * g.noise_rad_s},
        mag={"noise_ut": NOISE_FACTOR * m.noise_ut},
        residuals=residuals_of(seed),
        **world,
    )


def cases(duration_scale: float = 1.0) -> list[Case]:
    seed = load_scenario(SEED_SCENARIO)
    base = with_overrides(seed, simulation={"duration_s": round(3000.0 * duration_scale)})
    slow = with_overrides(
        seed,
        simulation={"duration_s": round(4000.0 * duration_scale)},
        gyro={"rate_hz": 5.0, "noise_rad_s": 1.5 * seed.gyro.noise_rad_s},
        mag={"rate_hz": 5.0, "noise_ut": 1.5 * seed.mag.noise_ut, "phase_s": 0.1},
    )
    fast = with_overrides(
        seed,
        simulation={"duration_s": round(1500.0 * duration_scale)},
        gyro={"rate_hz": 50.0, "noise_rad_s": 0.5 * seed.gyro.noise_rad_s},
        mag={"rate_hz": 50.0, "noise_ut": 0.5 * seed.mag.noise_ut, "phase_s": 0.01},
    )
    off = {"aero": {"cop_offset_b_m": COP_ACTUAL_M}}
    return [
        Case(
            "seed",
            "the study's boards at 10 Hz; two captures tuned at once",
            base,
            (_truth_of(base, 31), _truth_of(base, 32)),
        ),
        Case("slow", "5 Hz, nominal σ ×1.5; centre of pressure off", slow, (_truth_of(slow, 33, **off),)),
        Case(
            "fast",
            "50 Hz, nominal σ ×½; centre of pressure off, J2",
            fast,
            (_truth_of(fast, 34, **off, orbit={"j2": True}),),
        ),
    ]


def write_scenario(sc: Scenario, path: Path) -> Path:
    data = {k: v for k, v in dataclasses.asdict(sc).items() if k != "source"}
    write_output(path, "\n".join(toml_sections(data)) + "\n")
    return path


def simulate(sc: Scenario, capture: Path) -> None:
    with (
        TruthWriter(truth_paths(capture)[0], truth_metadata(sc)) as truth_writer,
        SafeWriter(capture, staged=True) as writer,
    ):
        for _, msgs in Emulator(sc, icd_codec(), truth_writer=truth_writer).frames(
            sc.simulation.duration_s, 1e9
        ):
            for m in msgs:
                writer.on_message_received(m)


def tuned(setup: tune_eval.Setup, objective: str, workers: Workers, design_size: int, max_evals: int):
    """The design, then Nelder–Mead from its best (``hil tune``'s sequence for more than two
    parameters): Nelder–Mead's result and the objective."""
    scored = tune.Objective(
        setup, objective, batch_map=lambda points: workers.map(tune_eval.evaluate_point, points)
    )
    results = tune.tune_sequence(
        scored, ("design", "nelder-mead"), design_size=design_size, max_evals=max_evals
    )
    return results[-1].best, scored


def validate(
    out: Path | None = None,
    *,
    design_size: int = 32,
    max_evals: int = 160,
    duration_scale: float = 1.0,
    local_workers: int | None = None,
    on_row: Callable[[dict], None] | None = None,
) -> list[dict]:
    """Each case simulated and tuned with the truth (ARMSE) and without it (nll), the nll
    result judged by the truth; the rows, also written to ``out``/tune-validation.json (new
    or empty; default ``runs/tune-validation``, or a fresh ``-2``, ``-3``…, hil.io.folders)."""
    out = output_folder(out, Path("runs/tune-validation"), VALIDATION_WRITES)
    rows = []
    for case in cases(duration_scale):
        started = time.monotonic()
        captures = [out / f"{case.name}-{k + 1}.log" for k in range(len(case.truths))]
        for truth, capture in zip(case.truths, captures, strict=True):
            simulate(truth, capture)
        cfg = load_filter(
            FLIGHT_FILTER, scenario=write_scenario(case.nominal, out / f"{case.name}.nominal.toml")
        )
        params = default_params(cfg)
        recs = [tune_eval.load_recording(c, truth_paths(c)[0]) for c in captures]
        with_truth = tune_eval.make_setup(recs, cfg, params, BURN_IN_S)
        hidden = dataclasses.replace(  # what the nll tuner sees
            with_truth, recordings=tuple(dataclasses.replace(r, truth=None) for r in recs)
        )
        tune_eval.warm_up(with_truth)
        with Workers(None, shared=with_truth, local_workers=local_workers) as w:
            by_armse, _ = tuned(with_truth, "armse", w, design_size, max_evals)
        with Workers(None, shared=hidden, local_workers=local_workers) as w:
            by_nll, scored = tuned(hidden, "nll", w, design_size, max_evals)
        judged = tune_eval.evaluate_point(with_truth, by_nll.point)  # the truth, read only now
        true_sigma = {
            "gyro.noise_rad_s": case.truths[0].gyro.noise_rad_s,
            "mag.noise_ut": case.truths[0].mag.noise_ut,
        }
        sigma_error = {k: by_nll.values[k] / v - 1.0 for k, v in true_sigma.items()}
        row = {
            "scenario": case.name,
            "description": case.description,
            "captures": [c.name for c in captures],
            "true_sigma": true_sigma,
            "nominal_sigma": {"gyro.noise_rad_s": cfg.gyro.noise_rad_s, "mag.noise_ut": cfg.mag.noise_ut},
            "armse_tuned": {**by_armse.values, "armse": by_armse.armse},
            "nll_tuned": {**by_nll.values, "armse": judged.armse, "nll": by_nll.nll},
            "sigma_error": sigma_error,
            "ratio": judged.armse / by_armse.armse,
            "evaluations": len(scored.evaluations),
            "passed": all(abs(e) <= SIGMA_TOLERANCE for e in sigma_error.values())
            and judged.armse <= ARMSE_RATIO_TARGET * by_armse.armse,
            "wall_time_s": round(time.monotonic() - started, 1),
        }
        rows.append(row)
        if on_row is not None:
            on_row(row)
    write_output(out / "tune-validation.json", jsonout.dumps(rows) + "\n")
    return rows
