"""accuracy.json's summary: the means over seeds, the worst seed, the residuals regime's
targets and verdicts (hil.app.accuracy), and the tables `hil accuracy` prints from it."""

from __future__ import annotations

import math

from hil.app.accuracy import RESIDUAL_TARGETS, summary
from hil.cli.accuracy import format_report

NAN = float("nan")


def run(seed, regime, t_conv, rms=0.1, bias=(0.001, -0.002, 0.0), offset=(0.01, 0.0, -0.05), verdict=None):
    return {
        "verdict": verdict or ("FAILED" if math.isnan(t_conv) else "HEALTHY"),
        "seed": seed,
        "regime": regime,
        "convergence_time_s": t_conv,
        "sigma_q": 0.001 * seed,
        "sigma_w_deg_s": NAN if math.isnan(t_conv) else 0.002 * seed,
        "armse": 0.01,
        "attitude_error_deg": {"rms": rms},
        "final_errors": {"gyro_bias_deg_s": list(bias), "mag_offset_ut": list(offset)},
    }


def test_the_mean_leaves_out_a_seed_without_the_figure_and_the_worst_seed_is_one_that_never_converged():
    runs = [run(1, "warm", 100.0), run(2, "warm", NAN), run(3, "warm", 300.0)]
    warm = summary(runs, None)["warm"]
    assert warm["mean"]["convergence_time_s"] == 200.0
    assert math.isclose(warm["mean"]["sigma_w_deg_s"], 0.004)  # seeds 1 and 3
    assert warm["worst_seed"] == 2 and math.isnan(warm["worst_convergence_time_s"])
    assert "cold" not in summary(runs, None) and "targets" not in warm


def test_each_residual_target_is_judged_on_the_worst_seed_and_worst_axis():
    limit = RESIDUAL_TARGETS
    at_limits = run(
        1,
        "residuals",
        limit["convergence_time_s"],
        rms=limit["attitude_error_rms_deg"],
        bias=(0.0, -limit["gyro_bias_error_deg_s"], 0.0),
        offset=(limit["mag_offset_error_ut"], 0.0, 0.0),
    )
    judged = summary([at_limits], 3.0)["residuals"]["targets"]
    assert all(judged["met"].values()) and judged["nees_att_met"]
    over = run(2, "residuals", 500.0, bias=(0.0, 0.0, -1.5 * limit["gyro_bias_error_deg_s"]))
    judged = summary([at_limits, over], 4.6)["residuals"]["targets"]
    assert judged["met"] == {**{k: True for k in limit}, "gyro_bias_error_deg_s": False}
    assert judged["worst"]["gyro_bias_error_deg_s"] == 1.5 * limit["gyro_bias_error_deg_s"]
    assert not judged["nees_att_met"]
    never = run(3, "residuals", NAN, rms=NAN)
    judged = summary([at_limits, never], NAN)["residuals"]["targets"]
    assert not judged["met"]["convergence_time_s"] and not judged["met"]["attitude_error_rms_deg"]
    assert not judged["nees_att_met"]


def test_the_printed_tables_say_which_target_is_not_met():
    runs = [run(1, "residuals", 200.0), run(2, "residuals", 700.0)]
    text = format_report({"runs": runs, "summary": summary(runs, 3.1)})
    worst = next(line for line in text.splitlines() if line.startswith("| worst"))
    assert worst.startswith("| worst | 700.0 (**not met**) | 0.100 (met) |"), worst
    assert "(target [2.0, 4.5]: met)" in text
    assert "| target | ≤ 600 every seed | ≤ 0.5 | ≤ 0.01 | ≤ 0.1 |" in text


def test_the_warm_and_cold_tables_print_each_seed_the_mean_and_the_worst_seed():
    runs = [run(1, "warm", 100.0), run(2, "warm", 300.0), run(1, "cold", 50.0), run(2, "cold", NAN)]
    lines = format_report({"runs": runs, "summary": summary(runs, None)}).splitlines()
    means = [line for line in lines if line.startswith("| **mean**")]
    assert means[0].startswith("| **mean** | **200.0** | **0.00150** | **0.00300** |"), means
    assert means[1].startswith("| **mean** | **50.0** |"), means
    assert "worst seed: 2 (convergence 300.0 s)" in lines
    assert sum(line.startswith("| 2 |") for line in lines) == 2


def test_the_verdicts_are_counted_against_the_truth_both_ways():
    runs = [
        run(1, "cold", 100.0),
        run(2, "cold", 150.0, verdict="FAILED"),  # converged, called FAILED: a false alarm
        run(3, "cold", NAN),
        run(4, "cold", NAN, verdict="SUSPECT"),  # never converged, not called FAILED: a miss
        run(5, "cold", NAN, verdict="HEALTHY"),  # a miss too
    ]
    cold = summary(runs, None)["cold"]
    assert cold["verdicts"] == {"HEALTHY": 2, "SUSPECT": 1, "FAILED": 2}
    assert cold["verdicts_against_truth"] == {
        "converged": 2,
        "converged_called_failed": 1,
        "never_converged": 3,
        "never_converged_not_called_failed": 2,
    }
