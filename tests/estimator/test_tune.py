"""The tuner on simulated captures, through the command line as a user runs it."""

import dataclasses
import json
import math

import numpy as np
import pytest

from estimator import tune as t
from estimator import tune_eval as te
from estimator.core import Estimator
from estimator.model import FilterModel
from estimator.rows import read_estimates
from estimator.tune_eval import model_at
from estimator.tune_output import filter_toml, toml_sections
from estimator.tune_params import PARAMETERS, filter_value, parse_params, values_of
from hil.app.workers import Workers
from hil.cli import main
from hil.config.filter import load_filter
from hil.config.scenario import load_scenario, with_overrides
from hil.config.schema import read_toml
from hil.icd.profile import icd_codec
from hil.icd.receiver import Receiver
from hil.icd.records import GyroHk, GyroRate, MagField
from hil.io.capture import read_capture
from hil.resources import FLIGHT_FILTER, SEED_SCENARIO


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """400 s of the seed scenario recorded off the virtual bus, with its truth beside it."""
    path = tmp_path_factory.mktemp("tune") / "run.log"
    assert main(["emulate", "-i", "virtual", "-d", "400", "--record", str(path)]) == 0
    return path


def tune(capture, out, *extra):
    assert (
        main(
            [
                "tune",
                str(capture),
                "-o",
                str(out),
                "--no-progress",
                "--grid-points",
                "5",
                "--max-evals",
                "15",
                *extra,
            ]
        )
        == 0
    )
    return json.loads((out / "tune.json").read_text())


def test_nelder_mead_is_no_worse_than_the_grid_which_is_no_worse_than_manual(capture, tmp_path):
    summary = tune(capture, tmp_path / "all", "--objective", "armse", "--params", "qq,qw")
    armse = {m["method"]: m["armse"] for m in summary["methods"]}
    assert armse["nelder-mead"] <= armse["grid"] <= armse["manual"]
    assert (tmp_path / "all" / "report.md").is_file() and (tmp_path / "all" / "heatmap.png").is_file()


def test_the_same_capture_gives_the_same_tuned_values(capture, tmp_path):
    first = tune(capture, tmp_path / "a", "--method", "nelder-mead", "--params", "qq,qw")["methods"][0]
    second = tune(capture, tmp_path / "b", "--method", "nelder-mead", "--params", "qq,qw")["methods"][0]
    assert first["values"] == second["values"] and set(first["values"]) == {
        "noise.q_att_per_s",
        "noise.q_rate_per_s",
    }


def test_the_tuned_filter_file_is_what_replay_takes(capture, tmp_path):
    summary = tune(
        capture,
        tmp_path / "t",
        "--method",
        "grid",
        "--objective",
        "nll",
        "--burn-in",
        "100",
        "--params",
        "qq,qw",
    )
    cfg = load_filter(tmp_path / "t" / "filter.toml")
    grid = summary["methods"][0]
    assert summary["best"] == grid["values"]
    assert (cfg.noise.q_att_per_s, cfg.noise.q_rate_per_s) == (
        grid["values"]["noise.q_att_per_s"],
        grid["values"]["noise.q_rate_per_s"],
    )
    assert (
        main(
            [
                "replay",
                str(capture),
                "--filter",
                str(tmp_path / "t" / "filter.toml"),
                "-o",
                str(tmp_path / "r"),
                "--rerun",
                "none",
            ]
        )
        == 0
    )
    assert (tmp_path / "t" / "autocorrelation.png").is_file()


def test_armse_without_truth_is_one_clear_error(capture, tmp_path, capsys):
    alone = tmp_path / "alone.log"
    alone.write_bytes(capture.read_bytes())
    assert main(["tune", str(alone), "--objective", "armse", "-o", str(tmp_path / "x"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "needs the truth" in err[0] and str(alone) in err[0]


def samples_from_capture(capture, out):
    """A lab's sample table, made from a capture's decoded frames (gyro and mag pair up by
    time: the magnetometer's 0.05 s phase is dropped to the gyro's instants)."""
    rx, gyro, mag, temp = Receiver(icd_codec()), [], [], 20.0
    t0 = None
    for msg in read_capture(capture):
        rec = rx.accept(msg)
        t0 = msg.timestamp if t0 is None else t0
        if isinstance(rec, GyroHk):
            temp = rec.temp_degc
        elif isinstance(rec, GyroRate):
            gyro.append((msg.timestamp - t0, *rec.rate_rad_s, temp))
        elif isinstance(rec, MagField):
            mag.append(rec.field_ut)
    n = min(len(gyro), len(mag))
    lines = ["t_s,gyro_x_rad_s,gyro_y_rad_s,gyro_z_rad_s,mag_x_ut,mag_y_ut,mag_z_ut,temp_degc"]
    lines += [",".join(f"{v:.9g}" for v in (*gyro[i][:4], *mag[i], gyro[i][4])) for i in range(n)]
    out.write_text("\n".join(lines) + "\n")
    return np.array([g[0] for g in gyro[:n]])


def test_a_sample_table_becomes_a_capture_that_replay_and_tune_take(capture, tmp_path):
    table = tmp_path / "lab.csv"
    samples_from_capture(capture, table)
    out = tmp_path / "lab.log"
    assert main(["convert", str(table), "-o", str(out)]) == 0
    assert main(["replay", str(out), "-o", str(tmp_path / "r"), "--rerun", "none"]) == 0

    est = read_estimates(tmp_path / "r" / "estimates.csv")
    assert len(est["t_s"]) > 5000 and est["sigma_att_deg"][-1] < 1.0  # it converged on the lab's data
    assert (
        main(
            [
                "tune",
                str(out),
                "--objective",
                "nll",
                "--method",
                "manual",
                "-o",
                str(tmp_path / "t"),
                "--no-progress",
                "--burn-in",
                "100",
            ]
        )
        == 0
    )


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        (lambda lines: [lines[0].replace("mag_y_ut", "mag_y"), *lines[1:]], "line 1: no column 'mag_y_ut'"),
        (
            lambda lines: [*lines[:5], lines[5].replace(lines[5].split(",")[1], "57.3", 1), *lines[6:]],
            "line 6: gyro_x_rad_s = 57.3 is outside ±2 rad/s",
        ),
        (lambda lines: [*lines[:8], lines[3], *lines[9:]], "line 9: t_s"),
    ],
    ids=["missing column", "degrees per second", "time going back"],
)
def test_a_bad_sample_table_is_one_line_naming_the_file_the_line_and_the_problem(
    capture, tmp_path, capsys, change, expected
):
    table = tmp_path / "lab.csv"
    samples_from_capture(capture, table)
    lines = table.read_text().splitlines()
    table.write_text("\n".join(change(lines)) + "\n")
    assert main(["convert", str(table), "-o", str(tmp_path / "x.log")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(table) in err[0] and expected in err[0], err


def test_the_nll_optimum_is_within_1_5_times_the_armse_optimum(capture, tmp_path):
    """Tuned from the frames alone, Q must do nearly as well as Q tuned against the truth:
    the ARMSE it achieves within 1.5×."""

    cfg = load_filter()
    params = parse_params("qq,qw", cfg)
    rec = te.load_recording(capture, capture.with_name("run.log.truth.csv"))
    with_truth = te.make_setup([rec], cfg, params, 100.0)
    by_armse = t.grid(t.Objective(with_truth, "armse"), 5).best
    hidden = te.make_setup(
        [te.Recording(rec.path, rec.kinds, rec.stamps_s, rec.values, None)], cfg, params, 100.0
    )
    by_nll = t.grid(t.Objective(hidden, "nll"), 5).best
    judged = te.evaluate_point(with_truth, by_nll.point)
    assert np.isnan(by_nll.armse)  # the nll tuner never saw the truth
    assert judged.armse <= 1.5 * by_armse.armse


def test_a_tuned_flight_filter_keeps_its_states_and_their_densities(tmp_path):
    """The filter file the tuner writes from filters/flight.toml: Qq and Qω replaced, the
    augmented states, their random-walk densities and start-up σ as they were."""
    path = tmp_path / "filter.toml"
    values = {"noise.q_att_per_s": 2e-10, "noise.q_rate_per_s": 3e-12}
    path.write_text(filter_toml(read_toml(FLIGHT_FILTER), FLIGHT_FILTER.parent, values, "tuned"))
    base, tuned = load_filter(FLIGHT_FILTER), load_filter(path)
    assert (tuned.noise.q_att_per_s, tuned.noise.q_rate_per_s) == (2e-10, 3e-12)
    assert tuned.estimate == base.estimate and tuned.init == base.init
    assert (
        dataclasses.replace(
            tuned.noise, q_att_per_s=base.noise.q_att_per_s, q_rate_per_s=base.noise.q_rate_per_s
        )
        == base.noise
    )


def test_the_tuner_tunes_the_flight_filter_s_q_and_keeps_its_states(capture, tmp_path):
    """`hil tune -f filters/flight.toml`: Nelder–Mead on the 12-state filter, its result written
    into a filter file that still estimates the gyro bias and the hard iron."""
    summary = tune(
        capture,
        tmp_path / "t",
        "--method",
        "nelder-mead",
        "--objective",
        "nll",
        "--max-evals",
        "8",
        "--burn-in",
        "100",
        "-f",
        str(FLIGHT_FILTER),
        "--params",
        "qq,qw",
    )
    cfg = load_filter(tmp_path / "t" / "filter.toml")
    best = summary["methods"][0]
    assert best["evaluations"] >= 3 and np.isfinite(best["nll"])
    assert (cfg.noise.q_att_per_s, cfg.noise.q_rate_per_s) == (
        best["values"]["noise.q_att_per_s"],
        best["values"]["noise.q_rate_per_s"],
    )
    assert cfg.estimate.gyro_bias and cfg.estimate.mag_offset
    assert cfg.noise.q_mag_offset_per_s == load_filter(FLIGHT_FILTER).noise.q_mag_offset_per_s


# ----------------------------------------------------------------------------- what is tuned


@pytest.mark.parametrize("name", ["qq", "qw", "qb", "qm", "r_gyro", "r_mag"])
def test_each_parameter_reaches_its_place_in_the_filter_and_the_written_file(name, tmp_path):
    """A parameter moved by a decade changes its own entries of Q or R and nothing else, and
    the filter file written with it gives the same model when read back."""
    cfg = load_filter(FLIGHT_FILTER)
    base = FilterModel.from_config(cfg)
    (p,) = parse_params(name, cfg)
    point = (math.log10(filter_value(cfg, p)) + 1.0,)
    moved = model_at(base, (p,), point)
    changed = {
        field: np.flatnonzero(getattr(moved, field) != getattr(base, field))
        for field in ("q_diag_per_s", "r_gyro", "r_mag")
    }
    layout = base.layout
    expected = {
        "qq": ("q_diag_per_s", [0, 1, 2]),
        "qw": ("q_diag_per_s", [3, 4, 5]),
        "qb": ("q_diag_per_s", list(range(layout.gyro_bias_at, layout.gyro_bias_at + 3))),
        "qm": ("q_diag_per_s", list(range(layout.mag_offset_at, layout.mag_offset_at + 3))),
        "r_gyro": ("r_gyro", [0, 1, 2]),
        "r_mag": ("r_mag", [0, 1, 2]),
    }[name]
    for field, at in changed.items():
        assert at.tolist() == (expected[1] if field == expected[0] else []), field
    scale = 100.0 if name.startswith("r_") else 10.0  # R holds σ², Q the density itself
    assert np.allclose(
        getattr(moved, expected[0])[expected[1]], scale * getattr(base, expected[0])[expected[1]]
    )
    written = tmp_path / "filter.toml"
    written.write_text(
        filter_toml(read_toml(FLIGHT_FILTER), FLIGHT_FILTER.parent, values_of((p,), point), "x")
    )
    again = FilterModel.from_config(load_filter(written))
    for field in ("q_diag_per_s", "r_gyro", "r_mag"):
        assert np.array_equal(getattr(again, field), getattr(moved, field)), field
    assert PARAMETERS[name].key in values_of((p,), point)


def emulated(tmp_path, name, gyro_noise_factor):
    """400 s of the seed scenario whose gyro's noise is ``gyro_noise_factor`` × the nominal."""
    sc = load_scenario(SEED_SCENARIO)
    sc = with_overrides(sc, gyro={"noise_rad_s": gyro_noise_factor * sc.gyro.noise_rad_s})
    path = tmp_path / f"{name}.toml"
    data = {k: v for k, v in dataclasses.asdict(sc).items() if k != "source"}
    path.write_text("\n".join(toml_sections(data)) + "\n")
    capture = tmp_path / f"{name}.log"
    assert main(["emulate", "-s", str(path), "-i", "virtual", "-d", "400", "--record", str(capture)]) == 0
    return capture


def test_a_capture_with_doubled_gyro_noise_makes_nll_choose_about_twice_the_gyro_sigma(tmp_path):
    """The filter's R is tuned from the frames alone: the σ it finds follows the boards'."""
    found = {}
    for name, factor in (("nominal", 1.0), ("doubled", 2.0)):
        summary = tune(
            emulated(tmp_path, name, factor),
            tmp_path / f"t-{name}",
            "--objective",
            "nll",
            "--params",
            "r_gyro",
            "--method",
            "nelder-mead",
            "--burn-in",
            "100",
        )
        found[name] = summary["best"]["gyro.noise_rad_s"]
    nominal = load_filter().gyro.noise_rad_s
    assert found["doubled"] > found["nominal"]
    assert 0.8 < found["nominal"] / nominal < 1.25 and 1.6 < found["doubled"] / found["nominal"] < 2.5, found


def test_the_study_s_armse_is_the_whole_run_and_the_burn_in_drops_the_start(capture, tmp_path):
    whole = tune(capture, tmp_path / "a", "--method", "manual", "--burn-in", "0")["methods"][0]
    later = tune(capture, tmp_path / "b", "--method", "manual", "--burn-in", "200")["methods"][0]
    assert whole["armse"] == whole["armse_whole_run"] == later["armse_whole_run"]
    assert later["armse"] < whole["armse"]  # the cold start's first minutes dominate the whole run's


def test_the_nis_objective_is_the_log_of_the_mean_nis_over_three(capture, tmp_path):
    summary = tune(capture, tmp_path / "n", "--objective", "nis", "--method", "manual", "--burn-in", "100")
    m = summary["methods"][0]
    assert m["nis_cost"] == pytest.approx(abs(math.log(m["nis"]["nis_mean"] / 3.0)), rel=1e-12)


def test_more_than_two_parameters_take_a_design_not_a_grid(capture, tmp_path, capsys):
    args = ["tune", str(capture), "-o", str(tmp_path / "g"), "--no-progress", "--method", "grid"]
    assert main([*args, "--params", "qq,qw,r_mag"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--method design" in err[0]
    assert main([*args, "--params", "qq,qb"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no gyro_bias state" in err[0]


def test_a_design_then_nelder_mead_is_no_worse_than_the_design_nor_the_manual_choice(capture, tmp_path):
    summary = tune(
        capture, tmp_path / "d", "--params", "qq,qw,r_gyro,r_mag", "--design-points", "8", "--burn-in", "100"
    )
    armse = {m["method"]: m["armse"] for m in summary["methods"]}
    assert armse["nelder-mead"] <= armse["design"] <= armse["manual"]
    assert set(summary["best"]) == {
        "noise.q_att_per_s",
        "noise.q_rate_per_s",
        "gyro.noise_rad_s",
        "mag.noise_ut",
    }


def test_candidates_on_two_processes_give_what_one_after_the_other_gives(capture):
    """The batched search (a grid round, Nelder–Mead's rounds) on two worker processes finds
    the very evaluations the sequential one does, in one process."""
    cfg = load_filter()
    setup = te.make_setup(
        [te.load_recording(capture, capture.with_name("run.log.truth.csv"))],
        cfg,
        parse_params("qq,qw", cfg),
        100.0,
    )
    here = t.Objective(setup, "armse")
    seq = t.tune_sequence(here, ("grid", "nelder-mead"), grid_points=3, max_evals=8)
    with Workers(None, shared=setup, local_workers=2) as w:
        there = t.Objective(setup, "armse", batch_map=lambda pts: w.map(te.evaluate_point, pts))
        par = t.tune_sequence(there, ("grid", "nelder-mead"), grid_points=3, max_evals=8)
    # repr: every float to its last bit, and NaN (a diverged candidate's NLL) equal to NaN
    assert [repr(r.best) for r in par] == [repr(r.best) for r in seq]
    assert sorted(map(repr, there.evaluations)) == sorted(map(repr, here.evaluations))


def test_an_evaluation_in_blocks_gives_the_rows_of_one_pass(capture, monkeypatch):
    """The tuner runs the estimator in blocks so that it can give up on a diverging candidate;
    the rows are those of one call over the whole capture, to the last bit."""
    cfg = load_filter()
    rec = te.load_recording(capture)
    whole = Estimator(cfg).process_block(rec.kinds, rec.stamps_s, rec.values).rows
    monkeypatch.setattr(te, "BLOCK_FRAMES", 1000)  # many blocks, one frame-to-frame edge each
    blocks = te.run_rows(rec, cfg, te.FilterModel.from_config(cfg))
    assert len(rec.kinds) > 5 * 1000 and np.array_equal(blocks, whole, equal_nan=True)


def test_a_candidate_whose_filter_keeps_diverging_is_given_up_on(capture):
    """σ_mag at the box's floor, 0.01 µT (the boards' is 0.88): the gate refuses the field, the
    filter diverges and restarts and restarts; the evaluation stops and says no objective
    has a value."""
    cfg = load_filter()
    rec = te.load_recording(capture)
    setup = te.make_setup([rec], cfg, parse_params("r_mag", cfg), 100.0)
    est = Estimator(cfg, te.model_at(setup.model, setup.params, (-2.0,)))
    est.process_block(rec.kinds, rec.stamps_s, rec.values)
    counts = est.counts
    assert counts["divergence_restarts"] + counts["invalid_state_resets"] > te.GIVE_UP_RESTARTS  # it does
    ev = te.evaluate_point(setup, (-2.0,))
    assert ev.updates == 0 and ev.nll == math.inf and math.isnan(ev.nis_mean)
    assert t.Objective(setup, "nll").value(ev) == t.OUTSIDE
