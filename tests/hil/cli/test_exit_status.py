"""Exit statuses: a fault asked for is not a failure; what cannot give an attitude is a user error."""

from __future__ import annotations

import contextlib
import io
import json

from hil.cli import main


def test_a_demo_with_a_fault_asked_for_exits_0_though_frames_were_lost(tmp_path):
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        status = main(
            [
                "demo",
                "-d",
                "60",
                "--no-rerun",
                "--json",
                "-o",
                str(tmp_path / "d"),
                "--fault",
                "loss:sensor=gyro,probability=0.2",
            ]
        )
    summary = json.loads(out.getvalue())
    assert sum(summary["bus"]["listener"]["lost"].values()) > 10
    assert status == 0


def test_a_table_of_samples_given_to_replay_points_to_convert(tmp_path, capsys):
    table = tmp_path / "lab.csv"
    table.write_text("t_s,gyro_x_rad_s,gyro_y_rad_s,gyro_z_rad_s\n0.0,0.1,0.0,0.0\n", encoding="utf-8")
    assert main(["replay", str(table), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"hil replay: error: {table}: a table of sensor samples, not a capture: make one with "
        "hil convert lab.csv -o CAPTURE"
    ]


def test_replay_refuses_a_can_filter_it_could_not_apply(tmp_path, capsys):
    assert (
        main(["replay", str(tmp_path / "x.log"), "--to-bus", "-i", "virtual", "--can-filter", "0A0:7FF"]) == 2
    )
    assert "--can-filter" in capsys.readouterr().err
