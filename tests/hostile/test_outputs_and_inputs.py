"""No output ever destroys an input, and one output policy everywhere (issue "Reliability III",
items 1, 2, 11's last clause and 12): every case a real ``hil`` process, every input's bytes
compared before and after."""

import os
import subprocess
import sys

import pytest
from helpers import REPO

from hil.cli import main


def hil(*args, cwd=REPO):
    """``hil ARGS`` in a process of its own: (exit status, stdout, stderr)."""
    done = subprocess.run(
        [sys.executable, "-m", "hil", *map(str, args)], cwd=cwd, capture_output=True, text=True, timeout=300
    )
    return done.returncode, done.stdout, done.stderr


def refused(rc, err, *words):
    """Exit 2 with one line, no traceback, naming each of ``words``."""
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, (rc, err)
    assert all(w in lines[0] for w in words), lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """20 s of the seed scenario, with its truth beside it."""
    path = tmp_path_factory.mktemp("cap") / "r9.log"
    assert main(["emulate", "-i", "virtual", "-d", "20", "-r", str(path)]) == 0
    return path


def snapshot(folder):
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}


# ------------------------------------------------------------------- an output is never an input


def test_rerun_saved_over_the_capture_itself_is_refused_and_the_capture_kept(capture, tmp_path):
    before = snapshot(capture.parent)
    rc, _, err = hil("replay", capture, "-o", tmp_path / "o", "--rerun", f"save:{capture}")
    refused(rc, err, str(capture), "is the input")
    assert snapshot(capture.parent) == before
    assert not (tmp_path / "o").exists()  # refused before any output was made


def test_rerun_saved_over_the_truth_is_refused_and_the_truth_kept(capture, tmp_path):
    before = snapshot(capture.parent)
    truth = capture.with_name(capture.name + ".truth.csv")
    rc, _, err = hil("replay", capture, "-o", tmp_path / "o", "--rerun", f"save:{truth}")
    refused(rc, err, "is the input")
    assert snapshot(capture.parent) == before


def test_a_forced_folder_holding_the_capture_keeps_it(capture, tmp_path):
    folder = tmp_path / "D"
    folder.mkdir()
    inside = folder / "capture.log"
    inside.write_bytes(capture.read_bytes())
    rc, _, err = hil("replay", inside, "-o", folder, "--force", "--rerun", f"save:{inside}")
    refused(rc, err, "is the input")
    assert inside.read_bytes() == capture.read_bytes()


def test_a_hard_link_to_the_capture_is_the_capture(capture, tmp_path):
    os.link(capture, tmp_path / "another-name.rrd")
    rc, _, err = hil(
        "replay", capture, "-o", tmp_path / "o", "--rerun", f"save:{tmp_path / 'another-name.rrd'}"
    )
    refused(rc, err, "is the input")
    assert (tmp_path / "another-name.rrd").read_bytes() == capture.read_bytes()


def test_two_outputs_of_one_run_that_are_one_file_are_refused(capture, tmp_path):
    (tmp_path / "o").mkdir()  # new and empty: -o takes it (a missing one --rerun save: refuses)
    rc, _, err = hil(
        "replay", capture, "-o", tmp_path / "o", "--rerun", f"save:{tmp_path / 'o' / 'estimates.csv'}"
    )
    refused(rc, err, "another output of this run")


# ------------------------------------------------------------- a refused --record empties nothing


def test_an_existing_recording_is_refused_without_force_and_kept(capture, tmp_path):
    ex = tmp_path / "ex.log"
    ex.write_bytes(capture.read_bytes())
    rc, _, err = hil("emulate", "-i", "virtual", "-d", "3", "--record", ex)
    refused(rc, err, str(ex), "--force")
    assert ex.read_bytes() == capture.read_bytes()


@pytest.mark.parametrize("spoil", ["truth a link", "truth JSON a folder"])
def test_a_refused_record_leaves_the_capture_it_would_replace_as_it_was(capture, tmp_path, spoil):
    ex = tmp_path / "ex.log"
    ex.write_bytes(capture.read_bytes())
    if spoil == "truth a link":
        (tmp_path / "ex.log.truth.csv").symlink_to(tmp_path / "elsewhere.csv")
    else:
        (tmp_path / "ex.log.truth.json").mkdir()
    rc, _, err = hil("emulate", "-i", "virtual", "-d", "3", "--record", ex, "--force")
    refused(rc, err, "ex.log.truth")
    assert ex.read_bytes() == capture.read_bytes()  # was emptied before the truth was refused


def test_convert_refuses_an_existing_capture_without_force_and_replaces_it_with_force(tmp_path):
    table = tmp_path / "s.csv"
    table.write_text(
        "t_s,gyro_x_rad_s,gyro_y_rad_s,gyro_z_rad_s,mag_x_ut,mag_y_ut,mag_z_ut,temp_degc\n0,0,0,0,20,0,10,20\n0.05,0,0,0,20,0,10,20\n"
    )
    out = tmp_path / "c.log"
    out.write_text("precious\n")
    rc, _, err = hil("convert", table, "-o", out)
    refused(rc, err, str(out), "--force")
    assert out.read_text() == "precious\n"
    rc, _, err = hil("convert", table, "-o", out, "--force")
    assert rc == 0, err
    assert "precious" not in out.read_text()


# ------------------------------------------------------- no folder for a refused input; never replaced


@pytest.mark.parametrize("name, text", [("gyro.csv", "t_s,gyro_x_rad_s\n0,0\n"), ("empty.log", "")])
def test_a_refused_capture_leaves_no_replay_folder(tmp_path, name, text):
    bad = tmp_path / name
    bad.write_text(text)
    rc, _, err = hil("replay", bad, "--rerun", "none")
    refused(rc, err, name)
    assert sorted(os.listdir(tmp_path)) == [name]


def test_a_second_replay_gets_a_folder_of_its_own(capture, tmp_path):
    log = tmp_path / "run.log"
    log.write_bytes(capture.read_bytes())
    for _ in range(2):
        rc, _, err = hil("replay", log, "--rerun", "none", "-f", "filters/seed.toml")
        assert rc in (0, 1), err  # 20 s is no time for a verdict, but it is a replay
    assert sorted(p for p in os.listdir(tmp_path) if p.startswith("run.log.replay")) == [
        "run.log.replay",
        "run.log.replay-2",
    ]
