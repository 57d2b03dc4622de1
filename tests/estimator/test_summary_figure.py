"""summary.png's drawing: the data it prepares, and the figure's panels."""

import numpy as np
import pytest
from scipy import stats

from estimator.rows import GYRO_BIAS, N_ROW, ROW, SIGMA_GYRO_BIAS
from estimator.summary_figure import NIS_BAND_95, ModeSpan, drawn, mode_spans, nis_inside_band, summary_figure
from hil.icd.records import Mode


def test_mode_spans_are_the_runs_of_one_mode_each_ending_where_the_next_begins():
    t = np.arange(8) * 0.5
    mode = np.array(
        [
            Mode.INIT,
            Mode.INIT,
            Mode.CONVERGING,
            Mode.TRACKING,
            Mode.TRACKING,
            Mode.DEGRADED,
            Mode.TRACKING,
            Mode.TRACKING,
        ],
        dtype=float,
    )
    assert mode_spans(t, mode) == [
        ModeSpan(0.0, 1.0, Mode.INIT),
        ModeSpan(1.0, 1.5, Mode.CONVERGING),
        ModeSpan(1.5, 2.5, Mode.TRACKING),
        ModeSpan(2.5, 3.0, Mode.DEGRADED),
        ModeSpan(3.0, 3.5, Mode.TRACKING),
    ]
    assert [s.name for s in mode_spans(t, mode)] == ["INIT", "CONVERGING", "TRACKING", "DEGRADED", "TRACKING"]


def test_one_mode_throughout_is_one_span_no_rows_none_and_an_unknown_mode_is_named_by_its_number():
    assert mode_spans(np.array([1.0, 2.0, 3.0]), np.full(3, Mode.TRACKING)) == [
        ModeSpan(1.0, 3.0, Mode.TRACKING)
    ]
    assert mode_spans(np.empty(0), np.empty(0)) == []
    assert mode_spans(np.array([0.0, 1.0]), np.array([9.0, 9.0]))[0].name == "mode 9"


@pytest.mark.parametrize(("n", "step"), [(10, 1), (3000, 1), (3001, 2), (110_000, 37)])
def test_a_series_is_drawn_with_at_most_3000_points(n, step):
    assert drawn(n) == slice(None, None, step)
    assert len(range(n)[drawn(n)]) <= 3000


def test_the_nis_band_is_chi_square_3_s_95_percent_and_holds_95_percent_of_its_draws():
    np.testing.assert_allclose(NIS_BAND_95, stats.chi2.ppf([0.025, 0.975], 3), rtol=1e-6)
    draws = np.random.default_rng(3).chisquare(3, 100_000)
    assert nis_inside_band(draws) == pytest.approx(0.95, abs=0.003)
    assert nis_inside_band(4 * draws) < 0.8


def run_rows(n=2000, gyro_bias=False):
    """Rows of a run converging on a constant attitude: gyro and magnetometer steps alternating."""
    rows = np.full((n, N_ROW), np.nan)
    rows[:, ROW.t_s] = 0.05 * np.arange(n)
    rows[:, ROW.kind] = np.arange(n) % 2
    rows[:, ROW.q0 : ROW.q3 + 1] = [1.0, 0.0, 0.0, 0.0]
    rows[:, ROW.omega_x_rad_s : ROW.omega_z_rad_s + 1] = 0.0
    rows[:, ROW.sigma_att_deg] = np.geomspace(30.0, 0.3, n)
    rows[:, ROW.nis] = np.random.default_rng(1).chisquare(3, n)
    rows[:, ROW.hypotheses] = 1
    rows[:, ROW.mode] = np.where(rows[:, ROW.t_s] < 20.0, Mode.CONVERGING, Mode.TRACKING)
    if gyro_bias:
        rows[:, GYRO_BIAS] = 1e-4
        rows[:, SIGMA_GYRO_BIAS] = 1e-5
    return rows


def titles(fig):
    return [ax.get_title() for ax in fig.axes]


def test_without_the_truth_the_attitude_panel_shows_sigma_alone_and_the_study_filter_has_no_state_panel():
    fig = summary_figure(run_rows())
    assert titles(fig)[0] == "attitude 1-σ (no truth)"
    assert len(fig.axes) == 3  # attitude, NIS, mode
    assert [t.get_text() for t in fig.axes[-1].get_legend().get_texts()] == ["CONVERGING", "TRACKING"]


def test_with_the_truth_the_error_is_drawn_and_a_gyro_bias_filter_gets_its_panel():
    truth = {"t_s": np.array([0.0, 200.0]), "q0": np.ones(2), "omega_x_rad_s": np.zeros(2)}
    truth |= {f"q{i}": np.zeros(2) for i in (1, 2, 3)} | {f"omega_{a}_rad_s": np.zeros(2) for a in "yz"}
    truth |= {f"gyro_bias_{a}_rad_s": np.full(2, 1e-4) for a in "xyz"}
    fig = summary_figure(run_rows(gyro_bias=True), truth)
    assert titles(fig)[0] == "attitude error and 1-σ"
    assert len(fig.axes) == 4 and titles(fig)[2].startswith("gyro bias")
    labels = [line.get_label() for line in fig.axes[0].get_lines()]
    assert "attitude error θ (truth)" in labels
    assert len(fig.axes[2].get_lines()) == 3 + 3 + 1  # estimate and truth per axis, the truth's key


def test_a_run_without_rows_is_a_figure_saying_so():
    fig = summary_figure(np.empty((0, N_ROW)))
    assert fig.axes[0].texts[0].get_text() == "no estimate rows"
