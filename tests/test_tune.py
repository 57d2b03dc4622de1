"""The tuner on simulated captures, through the command line as a user runs it."""

import json

import pytest

from estimator.config import load_filter
from hil.cli import main


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """400 s of the seed scenario recorded off the virtual bus, with its truth beside it."""
    path = tmp_path_factory.mktemp("tune") / "run.log"
    assert main(["emulate", "-i", "virtual", "-d", "400", "--record", str(path)]) == 0
    return path


def tune(capture, out, *extra):
    assert main(["tune", str(capture), "-o", str(out), "--no-progress", "--grid-points", "5", "--max-evals", "15",
                 *extra]) == 0  # fmt: skip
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
    assert main(["replay", str(capture), "--filter", str(tmp_path / "t" / "filter.toml"), "-o", str(tmp_path / "r"),
                 "--rerun", "none"]) == 0  # fmt: skip
    assert (tmp_path / "t" / "autocorrelation.png").is_file()


def test_armse_without_truth_is_one_clear_error(capture, tmp_path, capsys):
    alone = tmp_path / "alone.log"
    alone.write_bytes(capture.read_bytes())
    assert main(["tune", str(alone), "--objective", "armse", "-o", str(tmp_path / "x"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "needs the truth" in err[0] and str(alone) in err[0]
