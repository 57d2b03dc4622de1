"""Nothing clobbered, from the command line (real ``hil`` processes): an output folder given
with -o that is not empty is refused unless --force, no output goes through a symbolic link,
a default replay folder is never replaced, and outputs are 0644/0755 under a umask of 000."""

import json
import os
import subprocess
import sys

import can
import pytest
from helpers import REPO

from hil.cli import build_parser, main


def hil(*args, umask=None):
    """``hil ARGS`` in a process of its own: (exit status, stdout, stderr)."""
    done = subprocess.run(
        [sys.executable, "-m", "hil", *map(str, args)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
        preexec_fn=None if umask is None else lambda: os.umask(umask),
    )
    return done.returncode, done.stdout, done.stderr


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """30 s of the seed scenario, with its truth beside it."""
    path = tmp_path_factory.mktemp("cap") / "run.log"
    assert main(["emulate", "-i", "virtual", "-d", "30", "-r", str(path)]) == 0
    return path


def one_error_line(err):
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


FOLDER_COMMANDS = ("demo", "estimate", "replay", "tune", "accuracy", "faults")


@pytest.mark.parametrize("command", FOLDER_COMMANDS)
def test_every_command_that_writes_a_folder_takes_force(command):
    sub = build_parser()._subparsers._group_actions[0].choices[command]  # type: ignore[union-attr]
    assert "--force" in sub.format_help() and "--out" in sub.format_help()


@pytest.mark.parametrize(
    "args",
    [
        ("demo", "-d", "1"),
        ("estimate", "-i", "virtual", "-d", "1"),
        ("replay", "{capture}", "--rerun", "none"),
        ("tune", "{capture}", "--method", "manual"),
        ("accuracy", "-n", "1", "-d", "1", "-r", "warm"),
        ("faults", "-d", "2", "--window", "1", "2", "--random-frames", "1"),
    ],
    ids=lambda a: a[0],
)
def test_an_out_folder_that_is_not_empty_is_refused_in_one_line(args, capture, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    (out / "summary.json").write_text("an earlier run's")
    rc, _, err = hil(*(a.format(capture=capture) for a in args), "-o", out)
    assert rc == 2
    assert one_error_line(err).endswith(
        f"{out}: exists and is not empty; choose another -o, or give "
        "--force to write into it (the files this command writes are "
        "replaced, the rest left)"
    )
    assert sorted(os.listdir(out)) == ["notes.txt", "summary.json"]
    assert (out / "summary.json").read_text() == "an earlier run's"


def test_force_replaces_the_command_s_files_and_follows_no_link(capture, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    (out / "summary.json").symlink_to(victim)
    (out / "run.rrd").write_text("an earlier replay's")
    (out / "notes.txt").write_text("mine")
    rc, _, err = hil("replay", capture, "--rerun", "none", "-o", out, "--force")
    assert rc == 0, err
    assert victim.read_text() == "precious"
    assert not (out / "summary.json").is_symlink() and '"frames"' in (out / "summary.json").read_text()
    assert sorted(os.listdir(out)) == ["estimates.csv", "notes.txt", "summary.json", "summary.png"]


def test_a_recording_or_a_truth_file_is_never_written_through_a_link(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    (tmp_path / "link.log").symlink_to(victim)
    rc, _, err = hil("emulate", "-i", "virtual", "-d", "1", "-r", tmp_path / "link.log")
    assert rc == 2 and "link.log: a symbolic link" in one_error_line(err)
    (tmp_path / "run.log.truth.csv").symlink_to(victim)
    rc, _, err = hil("emulate", "-i", "virtual", "-d", "1", "-r", tmp_path / "run.log")
    assert rc == 2 and "run.log.truth.csv: a symbolic link" in one_error_line(err)
    assert victim.read_text() == "precious"


def test_a_default_replay_folder_is_named_after_the_whole_capture_and_never_replaced(capture, tmp_path):
    log = tmp_path / "run.log"
    log.write_bytes(capture.read_bytes())
    earlier = tmp_path / "run.log.replay"
    earlier.mkdir()
    (earlier / "run.rrd").write_text("an earlier replay's, with --rerun")
    rc, out, err = hil("replay", log, "--rerun", "none")
    assert rc == 0, err
    fresh = tmp_path / "run.log.replay-2"
    assert str(fresh / "estimates.csv") in out
    assert sorted(os.listdir(fresh)) == ["estimates.csv", "summary.json", "summary.png"]
    assert os.listdir(earlier) == ["run.rrd"]  # the comparison with another filter is kept


def test_outputs_are_0644_and_folders_0755_under_a_umask_of_000(capture, tmp_path):
    rc, _, err = hil("emulate", "-i", "virtual", "-d", "2", "-r", tmp_path / "rec" / "e.blf", umask=0)
    assert rc == 0, err
    rc, _, err = hil("replay", capture, "-o", tmp_path / "replay", umask=0)  # run.rrd too
    assert rc == 0, err
    made = [tmp_path / "rec", tmp_path / "replay"]
    made += [folder / name for folder in made for name in os.listdir(folder)]
    modes = {p.name: oct(p.stat().st_mode & 0o777) for p in made}
    expected = {p.name: oct(0o755 if p.is_dir() else 0o644) for p in made}
    assert modes == expected
    assert {"e.blf", "e.blf.truth.csv", "run.rrd", "summary.png"} <= set(modes)


# ----------------------------------------------------------------------------- truth files


def test_captures_of_one_stem_in_two_formats_keep_a_truth_each(tmp_path, capsys):
    """``--record run.log`` then ``--record run.blf`` with another scenario: each keeps its own
    truth, so replaying run.log still gives its own figures."""
    other = tmp_path / "other.toml"
    seed = (REPO / "scenarios" / "seed.toml").read_text()
    other.write_text(seed.replace("q_orb2b = [0.93969262,", "q_orb2b = [0.0, 1.0, 0.0, 0.0] #", 1))
    replay = ["replay", str(tmp_path / "run.log"), "-f", "filters/seed.toml", "--rerun", "none", "--json"]
    assert main(["emulate", "-i", "virtual", "-d", "60", "-r", str(tmp_path / "run.log")]) == 0
    capsys.readouterr()
    assert main(replay) == 0
    before = json.loads(capsys.readouterr().out)
    assert (
        main(["emulate", "-i", "virtual", "-d", "60", "-s", str(other), "-r", str(tmp_path / "run.blf")]) == 0
    )
    capsys.readouterr()
    assert main(replay) == 0
    after = json.loads(capsys.readouterr().out)
    assert after["truth"] == before["truth"] == str(tmp_path / "run.log.truth.csv")
    assert after["armse"] == before["armse"]
    assert {"run.log.truth.csv", "run.log.truth.json", "run.blf.truth.csv", "run.blf.truth.json"} <= set(
        os.listdir(tmp_path)
    )


def test_a_truth_named_the_old_way_is_used_only_when_no_new_one_is_there_and_said(capture, tmp_path):
    log = tmp_path / "old.log"
    log.write_bytes(capture.read_bytes())
    truth = capture.with_name(capture.name + ".truth.csv").read_text()
    (tmp_path / "old.truth.csv").write_text(truth)
    rc, _, err = hil("replay", log, "--rerun", "none", "-o", tmp_path / "a")
    assert rc == 0, err
    assert "hil replay: truth old.truth.csv found by its old name" in err
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert summary["truth"] == str(tmp_path / "old.truth.csv") and "old name" in summary["notes"][0]
    assert summary["samples"] > 0
    (tmp_path / "old.log.truth.csv").write_text(truth)
    rc, _, err = hil("replay", log, "--rerun", "none", "-o", tmp_path / "b")
    assert rc == 0 and "old name" not in err, err
    assert json.loads((tmp_path / "b" / "summary.json").read_text())["truth"] == str(
        tmp_path / "old.log.truth.csv"
    )


# ----------------------------------------------------------------------------- summary.json on error


def test_a_replay_whose_truth_cannot_be_used_is_refused_before_it_runs(capture, tmp_path):
    lines = capture.with_name(capture.name + ".truth.csv").read_text().splitlines()
    gone = lines[0].split(",").index("omega_y_rad_s")
    bad = tmp_path / "bad.truth.csv"
    bad.write_text(
        "".join(",".join(c for i, c in enumerate(ln.split(",")) if i != gone) + "\n" for ln in lines)
    )
    rc, _, err = hil("replay", capture, "--rerun", "none", "-t", bad, "-o", tmp_path / "out")
    assert rc == 2
    line = one_error_line(err)
    assert line.startswith(f"hil replay: error: {bad}") and "omega_y_rad_s" in line, line
    # the truth is checked as it is read, before the replay: nothing was estimated to keep
    assert not (tmp_path / "out" / "estimates.csv").exists()


def test_a_cut_capture_s_replay_writes_its_summary_with_the_error(capture, tmp_path):
    blf = tmp_path / "cut.blf"
    with can.LogReader(str(capture)) as reader, can.Logger(str(tmp_path / "whole.blf")) as writer:
        for msg in reader:
            msg.channel = None
            writer.on_message_received(msg)
    data = (tmp_path / "whole.blf").read_bytes()
    blf.write_bytes(data[: len(data) // 2])
    rc, _, err = hil("replay", blf, "--rerun", "none", "-o", tmp_path / "out")
    assert rc == 2
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert one_error_line(err) == f"hil replay: error: {summary['error']}"
    assert "truncated" in summary["error"] and 0 < summary["frames"] < 693, summary
    assert summary["bus"]["received"] == summary["frames"]


# ----------------------------------------------------------------------------- convert


@pytest.mark.parametrize("how", ["same", "dot", "symlink", "hardlink"])
def test_convert_refuses_to_write_over_its_input(tmp_path, how):
    table = tmp_path / "X.csv"
    rows = [f"{0.1 * i:.1f},0.01,0.0,0.0,20.0,5.0,10.0,20.0" for i in range(50)]
    table.write_text(
        "t_s,gyro_x_rad_s,gyro_y_rad_s,gyro_z_rad_s,mag_x_ut,mag_y_ut,mag_z_ut,temp_degc\n"
        + "\n".join(rows)
        + "\n"
    )
    before = table.read_text()
    out = {
        "same": table,
        "dot": tmp_path / "." / "X.csv",
        "symlink": tmp_path / "link.csv",
        "hardlink": tmp_path / "hard.csv",
    }[how]
    if how == "symlink":
        out.symlink_to(table)
    if how == "hardlink":
        os.link(table, out)
    rc, _, err = hil("convert", table, "-o", out)
    line = one_error_line(err)
    assert (
        rc == 2
        and line
        == f"hil convert: error: {out}: is the input {table}; choose another output, it would be overwritten"
    )
    assert table.read_text() == before
