"""The tuning report's flags: a result on its search box's bounds, and a mean NIS outside its
χ² band, each said in words."""

import math

import numpy as np

from estimator.rows import N_ROW, ROW
from estimator.tune import MethodResult
from estimator.tune_eval import Evaluation
from estimator.tune_params import PARAMETERS
from estimator.tune_report import BOUND_TOLERANCE_DECADES, bound_flags, nis_consistency, nis_flag


def qq_qw():
    return (PARAMETERS["qq"], PARAMETERS["qw"])


def result_at(method, q_att, q_rate, *, grid_log10=(-14.0, -6.0)):
    """A method's result at (Qq, Qω), as the report's flags take it: searched over the grid's
    axes, the box (Nelder–Mead), or nothing (manual)."""
    point = (math.log10(q_att), math.log10(q_rate))
    best = Evaluation(point, {}, math.nan, math.nan, 0.0, 3.0, 1, math.nan)
    if method == "manual":
        return MethodResult(method, best, [])
    if method != "grid":
        return MethodResult(method, best, [], searched=tuple(p.box_log10 for p in qq_qw()))
    axes = (np.linspace(*grid_log10, 5), np.linspace(*grid_log10, 5))
    return MethodResult(method, best, [], np.zeros((5, 5)), axes, searched=(grid_log10, grid_log10))


def qq_qw_result(method, q_att, q_rate):
    """(result, its parameters) as bound_flags takes them."""
    return result_at(method, q_att, q_rate), qq_qw()


def test_a_result_on_the_search_box_s_lower_bound_is_flagged_naming_the_parameter():
    (flag,) = bound_flags(*qq_qw_result("nelder-mead", 1e-10, 1e-16))
    assert "lower bound of Qω" in flag and "noise.q_rate_per_s = 1e-16" in flag and "1e-16…1e-4" in flag


def test_a_result_within_the_tolerance_of_the_upper_bound_is_flagged_and_one_inside_it_is_not():
    near = 10 ** (-4.0 - 0.9 * BOUND_TOLERANCE_DECADES)
    inside = 10 ** (-4.0 - 1.1 * BOUND_TOLERANCE_DECADES)
    (flag,) = bound_flags(*qq_qw_result("nelder-mead", near, 1e-10))
    assert "upper bound of Qq" in flag and "q_att_per_s" in flag
    assert bound_flags(*qq_qw_result("nelder-mead", inside, 1e-10)) == []
    assert bound_flags(*qq_qw_result("nelder-mead", 1e-10, 1e-10)) == []


def test_the_grid_s_bounds_are_its_own_edges_and_the_manual_choice_has_none():
    flags = bound_flags(*qq_qw_result("grid", 1e-14, 1e-6))
    assert len(flags) == 2
    assert "lower bound of Qq" in flags[0] and "upper bound of Qω" in flags[1]
    assert all("the grid spans 1e-14…1e-6" in f for f in flags)
    assert bound_flags(*qq_qw_result("grid", 1e-10, 1e-8)) == []
    assert bound_flags(*qq_qw_result("manual", 1e-16, 1e-4)) == []


def nis_rows(nis_values):
    """Estimate rows after the bank has chosen, 0.1 s apart, with these NIS."""
    rows = np.zeros((len(nis_values), N_ROW))
    rows[:, ROW.t_s] = 0.1 * np.arange(len(nis_values))
    rows[:, ROW.hypotheses] = 1
    rows[:, ROW.nis] = nis_values
    return rows


def test_a_mean_nis_inside_its_band_is_not_flagged_and_one_outside_is_said_above_or_below():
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
    rows = nis_rows(np.r_[np.full(100, 50.0), np.full(900, 3.0)])  # the first 10 s far off
    assert nis_consistency(rows, burn_in_s=10.0)["nis_mean"] == 3.0
    assert nis_flag(nis_consistency(rows, burn_in_s=10.0)) is None
    flag = nis_flag(nis_consistency(rows, burn_in_s=1000.0))
    assert "no update scored" in flag and "nan" not in flag
