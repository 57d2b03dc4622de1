"""The tuner on simulated captures, through the command line as a user runs it."""

import json
import math

import numpy as np
import pytest

from hil.cli import main
from hil.config.filter import load_filter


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
    summary = tune(capture, tmp_path / "all", "--objective", "armse")
    armse = {m["method"]: m["armse"] for m in summary["methods"]}
    assert armse["nelder-mead"] <= armse["grid"] <= armse["manual"]
    assert (tmp_path / "all" / "report.md").is_file() and (tmp_path / "all" / "heatmap.png").is_file()


def test_the_same_capture_gives_the_same_tuned_q(capture, tmp_path):
    first = tune(capture, tmp_path / "a", "--method", "nelder-mead")["methods"][0]
    second = tune(capture, tmp_path / "b", "--method", "nelder-mead")["methods"][0]
    assert (first["q_att_per_s"], first["q_rate_per_s"]) == (second["q_att_per_s"], second["q_rate_per_s"])


def test_the_tuned_filter_file_is_what_replay_takes(capture, tmp_path):
    summary = tune(capture, tmp_path / "t", "--method", "grid", "--objective", "nll", "--burn-in", "100")
    cfg = load_filter(tmp_path / "t" / "filter.toml")
    grid = summary["methods"][0]
    assert (cfg.noise.q_att_per_s, cfg.noise.q_rate_per_s) == (grid["q_att_per_s"], grid["q_rate_per_s"])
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
    import numpy as np

    from hil.icd.codec import Codec
    from hil.icd.receiver import Receiver
    from hil.icd.records import GyroHk, GyroRate, MagField
    from hil.io.capture import read_capture

    rx, gyro, mag, temp = Receiver(Codec.load()), [], [], 20.0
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
    from estimator.rows import read_estimates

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
    the ARMSE it achieves within 1.5× (the validation issue's factor)."""
    from estimator import tune as t

    cfg = load_filter()
    rec = t.load_recording(capture, capture.with_name("run.log.truth.csv"))
    by_armse = t.grid(t.Objective([rec], cfg, "armse"), 5).best
    hidden = t.Recording(rec.path, rec.kinds, rec.stamps_s, rec.values, None)
    by_nll = t.grid(t.Objective([hidden], cfg, "nll", burn_in_s=100.0), 5).best
    judged = t.Objective([rec], cfg, "armse").evaluation(
        (np.log10(by_nll.q_att_per_s), np.log10(by_nll.q_rate_per_s))
    )
    assert np.isnan(by_nll.armse)  # the nll tuner never saw the truth
    assert judged.armse <= 1.5 * by_armse.armse


def test_a_tuned_flight_filter_keeps_its_states_and_their_densities(tmp_path):
    """The filter file the tuner writes from filters/flight.toml: Qq and Qω replaced, the
    augmented states, their random-walk densities and start-up σ as they were."""
    import dataclasses

    from estimator.tune import filter_toml
    from hil.config.schema import read_toml
    from hil.resources import FLIGHT_FILTER

    path = tmp_path / "filter.toml"
    path.write_text(filter_toml(read_toml(FLIGHT_FILTER), FLIGHT_FILTER.parent, 2e-10, 3e-12, "tuned"))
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
    from hil.resources import FLIGHT_FILTER

    summary = tune(capture, tmp_path / "t", "--method", "nelder-mead", "--objective", "nll",
                   "--max-evals", "8", "--burn-in", "100", "-f", str(FLIGHT_FILTER))  # fmt: skip
    cfg = load_filter(tmp_path / "t" / "filter.toml")
    best = summary["methods"][0]
    assert best["evaluations"] >= 3 and np.isfinite(best["nll"])
    assert (cfg.noise.q_att_per_s, cfg.noise.q_rate_per_s) == (best["q_att_per_s"], best["q_rate_per_s"])
    assert cfg.estimate.gyro_bias and cfg.estimate.mag_offset
    assert cfg.noise.q_mag_offset_per_s == load_filter(FLIGHT_FILTER).noise.q_mag_offset_per_s


# ----------------------------------------------------------------------------- the report's flags


def result_at(method, q_att, q_rate, *, grid_log10=(-14.0, -6.0)):
    """A method's result at (Qq, Qω) with no rows, as the report's flags take it."""
    from estimator.tune import Evaluation, MethodResult

    best = Evaluation(q_att, q_rate, math.nan, 0.0, math.nan, rows=())
    if method != "grid":
        return MethodResult(method, best, [])
    axes = (np.linspace(*grid_log10, 5), np.linspace(*grid_log10, 5))
    return MethodResult(method, best, [], np.zeros((5, 5)), axes)


def test_a_result_on_the_search_box_s_lower_bound_is_flagged_naming_the_parameter():
    from estimator.tune_report import bound_flags

    (flag,) = bound_flags(result_at("nelder-mead", 1e-10, 1e-16))
    assert "lower bound of Qω" in flag and "q_rate_per_s = 1e-16" in flag and "1e-16…1e-4" in flag


def test_a_result_within_the_tolerance_of_the_upper_bound_is_flagged_and_one_inside_it_is_not():
    from estimator.tune_report import BOUND_TOLERANCE_DECADES, bound_flags

    near = 10 ** (-4.0 - 0.9 * BOUND_TOLERANCE_DECADES)
    inside = 10 ** (-4.0 - 1.1 * BOUND_TOLERANCE_DECADES)
    (flag,) = bound_flags(result_at("nelder-mead", near, 1e-10))
    assert "upper bound of Qq" in flag and "q_att_per_s" in flag
    assert bound_flags(result_at("nelder-mead", inside, 1e-10)) == []
    assert bound_flags(result_at("nelder-mead", 1e-10, 1e-10)) == []


def test_the_grid_s_bounds_are_its_own_edges_and_the_manual_choice_has_none():
    from estimator.tune_report import bound_flags

    flags = bound_flags(result_at("grid", 1e-14, 1e-6))
    assert len(flags) == 2
    assert "lower bound of Qq" in flags[0] and "upper bound of Qω" in flags[1]
    assert all("the grid spans 1e-14…1e-6" in f for f in flags)
    assert bound_flags(result_at("grid", 1e-10, 1e-8)) == []
    assert bound_flags(result_at("manual", 1e-16, 1e-4)) == []


def nis_rows(nis_values):
    """Estimate rows after the bank has chosen, 0.1 s apart, with these NIS."""
    from estimator.rows import N_ROW, ROW

    rows = np.zeros((len(nis_values), N_ROW))
    rows[:, ROW.t_s] = 0.1 * np.arange(len(nis_values))
    rows[:, ROW.hypotheses] = 1
    rows[:, ROW.nis] = nis_values
    return rows


def test_a_mean_nis_inside_its_band_is_not_flagged_and_one_outside_is_said_above_or_below():
    from estimator.tune_report import nis_consistency, nis_flag

    chi2_3 = np.random.default_rng(7).chisquare(3, 4000)
    chi2_3 *= 3.0 / chi2_3.mean()  # the mean expected, exactly
    consistent = nis_consistency(nis_rows(chi2_3), burn_in_s=0.0)
    assert consistent["band_lo"] < consistent["nis_mean"] < consistent["band_hi"]
    assert nis_flag(consistent) is None
    above = nis_flag(nis_consistency(nis_rows(1.2 * chi2_3), burn_in_s=0.0))
    below = nis_flag(nis_consistency(nis_rows(0.8 * chi2_3), burn_in_s=0.0))
    assert above.startswith("mean NIS 3.600") and "above its 95 % band [2.9" in above
    assert below.startswith("mean NIS 2.400") and "below its 95 % band" in below


def test_the_nis_is_scored_after_the_burn_in_only_and_none_scored_is_said_in_words():
    from estimator.tune_report import nis_consistency, nis_flag

    rows = nis_rows(np.r_[np.full(100, 50.0), np.full(900, 3.0)])  # the first 10 s far off
    assert nis_consistency(rows, burn_in_s=10.0)["nis_mean"] == 3.0
    assert nis_flag(nis_consistency(rows, burn_in_s=10.0)) is None
    flag = nis_flag(nis_consistency(rows, burn_in_s=1000.0))
    assert "no update scored" in flag and "nan" not in flag
