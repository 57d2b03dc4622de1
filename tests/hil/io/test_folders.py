"""Output folders and files (hil.io.folders): a default folder is always fresh, a chosen one
is refused when not empty unless forced, no output is written through a link or over an
input, and a file is written under a temporary name and renamed only once complete."""

import os

import pytest

from hil.errors import HilError
from hil.io.folders import (
    chosen_folder,
    fresh_folder,
    open_output,
    output_folder,
    refuse_aliases,
    refuse_overwriting_inputs,
    write_output,
)


def test_two_runs_started_in_the_same_second_get_folders_of_their_own(tmp_path):
    base = tmp_path / "runs" / "demo-20261217-120000"
    assert [fresh_folder(base) for _ in range(3)] == [
        base,
        base.with_name(base.name + "-2"),
        base.with_name(base.name + "-3"),
    ]


def test_a_chosen_folder_that_is_not_empty_is_refused_and_with_force_only_our_files_go(tmp_path):
    out = tmp_path / "out"
    assert chosen_folder(out, ("summary.json",)) == out  # new: made
    assert chosen_folder(out, ("summary.json",)) == out  # empty: used
    (out / "summary.json").write_text("old run")
    (out / "notes.txt").write_text("mine")
    (out / "warm-seed1").mkdir()
    with pytest.raises(HilError, match=r"not empty.*--force"):
        chosen_folder(out, ("summary.json",))
    chosen_folder(out, ("summary.json", "warm-seed*"), force=True)
    assert sorted(os.listdir(out)) == ["notes.txt"]


def test_force_never_removes_an_input_of_the_run(tmp_path):
    (tmp_path / "filter.toml").write_text("[noise]\n")
    with pytest.raises(HilError, match="is the input"):
        chosen_folder(tmp_path, ("filter.toml",), force=True, inputs=(tmp_path / "filter.toml",))
    assert (tmp_path / "filter.toml").read_text() == "[noise]\n"


def test_a_default_folder_beside_an_input_is_never_replaced(tmp_path):
    default = tmp_path / "run.log.replay"
    default.mkdir()
    (default / "run.rrd").write_text("an earlier replay's")
    out = output_folder(None, default, ("run.rrd", "estimates.csv"))
    assert out == tmp_path / "run.log.replay-2" and os.listdir(out) == []
    assert (default / "run.rrd").read_text() == "an earlier replay's"


def test_a_file_is_renamed_into_place_only_once_complete(tmp_path):
    target = tmp_path / "estimates.csv"
    target.write_text("an earlier run's")
    f = open_output(target, "w", encoding="utf-8")
    f.write("half of a run")
    f.flush()
    assert target.read_text() == "an earlier run's"  # still, while it is written
    f.close()
    assert target.read_text() == "half of a run"
    assert sorted(os.listdir(tmp_path)) == ["estimates.csv"]  # no temporary name left


def test_a_file_whose_run_failed_leaves_the_old_one_as_it_was(tmp_path):
    target = tmp_path / "summary.png"
    target.write_bytes(b"an earlier run's")
    with pytest.raises(RuntimeError), open_output(target, "wb") as f:
        f.write(b"half")
        raise RuntimeError("the run failed")
    assert target.read_bytes() == b"an earlier run's"
    assert sorted(os.listdir(tmp_path)) == ["summary.png"]


def test_a_file_whose_run_failed_with_no_old_one_keeps_what_it_wrote(tmp_path):
    target = tmp_path / "estimates.csv"
    with pytest.raises(RuntimeError), open_output(target, "w", encoding="utf-8") as f:
        f.write("rows before the crash")
        raise RuntimeError("the run failed")
    assert target.read_text() == "rows before the crash"
    assert sorted(os.listdir(tmp_path)) == ["estimates.csv"]


def test_a_file_written_in_place_is_at_its_name_from_the_start(tmp_path):
    target = tmp_path / "capture.log"
    with open_output(target, "w", in_place=True, encoding="utf-8") as f:
        f.write("(1.0) vcan0 123#00\n")
        f.flush()
        assert target.read_text() == "(1.0) vcan0 123#00\n"


def test_two_outputs_that_are_one_file_are_refused(tmp_path):
    (tmp_path / "out").mkdir()
    with pytest.raises(HilError, match="another output of this run"):
        refuse_aliases(
            [tmp_path / "out" / "estimates.csv", tmp_path / "out" / ".." / "out" / "estimates.csv"], ()
        )
    (tmp_path / "a.csv").write_text("x")
    os.link(tmp_path / "a.csv", tmp_path / "b.csv")
    with pytest.raises(HilError, match="another output of this run"):
        refuse_aliases([tmp_path / "a.csv", tmp_path / "b.csv"], ())


def test_an_output_that_is_an_input_by_a_hard_link_is_refused(tmp_path):
    (tmp_path / "run.log").write_text("frames")
    os.link(tmp_path / "run.log", tmp_path / "other-name.rrd")
    with pytest.raises(HilError, match="is the input"):
        refuse_aliases([tmp_path / "other-name.rrd"], [tmp_path / "run.log"])
    assert (tmp_path / "run.log").read_text() == "frames"


def test_an_output_is_never_written_through_a_symbolic_link(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    (tmp_path / "summary.json").symlink_to(victim)
    with pytest.raises(HilError, match="symbolic link"):
        write_output(tmp_path / "summary.json", "{}")
    assert victim.read_text() == "precious"


def test_an_output_over_a_hard_link_leaves_the_other_name_as_it_was(tmp_path):
    other = tmp_path / "other.csv"
    other.write_text("precious")
    os.link(other, tmp_path / "estimates.csv")
    write_output(tmp_path / "estimates.csv", "new")
    assert other.read_text() == "precious" and (tmp_path / "estimates.csv").read_text() == "new"


def test_outputs_are_made_0644_whatever_the_umask(tmp_path):
    old = os.umask(0)
    try:
        with open_output(tmp_path / "a.csv") as f:
            f.write("x")
        folder = fresh_folder(tmp_path / "f")
    finally:
        os.umask(old)
    assert (tmp_path / "a.csv").stat().st_mode & 0o777 == 0o644
    assert folder.stat().st_mode & 0o777 == 0o755


def test_an_output_that_is_an_input_by_another_name_is_refused(tmp_path):
    table = tmp_path / "x.csv"
    table.write_text("t_s\n")
    os.link(table, tmp_path / "hard.csv")
    (tmp_path / "soft.csv").symlink_to(table)
    for out in (table, tmp_path / "." / "x.csv", tmp_path / "hard.csv", tmp_path / "soft.csv"):
        with pytest.raises(HilError, match="is the input"):
            refuse_overwriting_inputs([out], [table])
    refuse_overwriting_inputs([tmp_path / "new.log"], [table])  # not there yet: not the input
