"""Hostile numbers on the command line: each bounded where it is parsed, with where the bound
comes from, and refused in one line with exit status 2 (argparse's own error prints the
whole usage first). Before, these were tracebacks (an OverflowError from time.sleep or
round(inf), a NaN into a BLF date), runs that never end (10⁸ grid points, 0 jobs), or
captures written with ``(nan)`` stamps."""

from __future__ import annotations

import pytest
from helpers import run_hil

TABLE = "t_s,gyro_x_rad_s,gyro_y_rad_s,gyro_z_rad_s,mag_x_ut,mag_y_ut,mag_z_ut,temp_degc\n" + "".join(
    f"{0.1 * i:.1f},0.01,0,0,20,0,30,20\n" for i in range(50)
)
CAPTURE = "(1.000000) vcan0 010#0000000000000000\n(2.000000) vcan0 010#0000000000000001\n"

CASES = {
    "emulate --duration 1e300": (("emulate", "-i", "virtual", "-d", "1e300"), "-d/--duration"),
    "emulate --speed 1e-300": (("emulate", "-i", "virtual", "-d", "5", "--speed", "1e-300"), "--speed"),
    "demo --duration 1e300": (("demo", "-d", "1e300", "--no-rerun", "-o", "demo"), "-d/--duration"),
    "accuracy --duration 1e300": (("accuracy", "-n", "1", "-d", "1e300", "-o", "acc"), "-d/--duration"),
    "replay --speed 1e-300": (("replay", "c.log", "--speed", "1e-300", "--rerun", "none"), "--speed"),
    "convert --base-time nan to .blf": (
        ("convert", "s.csv", "-o", "x.blf", "--base-time", "nan"),
        "--base-time",
    ),
    "convert --base-time nan to .asc": (
        ("convert", "s.csv", "-o", "x.asc", "--base-time", "nan"),
        "--base-time",
    ),
    "convert --base-time nan to .trc": (
        ("convert", "s.csv", "-o", "x.trc", "--base-time", "nan"),
        "--base-time",
    ),
    "convert --base-time nan to .log": (
        ("convert", "s.csv", "-o", "x.log", "--base-time", "nan"),
        "--base-time",
    ),
    "convert --base-time 1e300 to .blf": (
        ("convert", "s.csv", "-o", "y.blf", "--base-time", "1e300"),
        "--base-time",
    ),
    "tune --grid-points 10^8": (
        ("tune", "c.log", "--objective", "nll", "--grid-points", "100000000", "-o", "t"),
        "--grid-points",
    ),
    "tune --burn-in nan": (
        ("tune", "c.log", "--objective", "nll", "--burn-in", "nan", "-o", "t"),
        "--burn-in",
    ),
    "accuracy --jobs 0": (("accuracy", "-n", "1", "-j", "0", "-o", "acc"), "-j/--jobs"),
    "accuracy --seeds -3": (("accuracy", "-n", "-3", "-o", "acc"), "-n/--seeds"),
    "faults --random-frames -1": (("faults", "--random-frames", "-1", "-o", "f"), "--random-frames"),
    "emulate --duration abc": (("emulate", "-i", "virtual", "-d", "abc"), "-d/--duration"),
}


@pytest.mark.parametrize("case", CASES)
def test_a_hostile_number_is_refused_in_one_line(tmp_path, case):
    args, option = CASES[case]
    (tmp_path / "s.csv").write_text(TABLE)
    (tmp_path / "c.log").write_text(CAPTURE)
    run = run_hil(*args, cwd=tmp_path, timeout_s=60)
    line = run.one_line_error(args[0], f"argument {option}: ")
    assert line.endswith(f"(see hil {args[0]} --help)")
    assert not any(tmp_path.glob("x.*")) and not any(tmp_path.glob("y.*"))  # nothing written


def test_a_fault_window_that_ends_before_it_starts_is_refused(tmp_path):
    """Before: ``--window 400 300`` ran the whole table of faults in an empty window."""
    run = run_hil("faults", "--window", "400", "300", "-o", tmp_path / "f", cwd=tmp_path, timeout_s=60)
    assert "expected START < END" in run.one_line_error("faults", "--window 400 300")


@pytest.mark.parametrize("option", ["--realtim", "--warm", "--bogus"])
def test_no_option_is_taken_from_its_prefix_and_the_subcommand_names_its_own_help(capsys, option):
    """``--realtim`` is not ``--realtime`` (which would start a 20-minute real-time replay), and
    the one line points at the subcommand's help, where its options are."""
    from hil.cli import main

    with pytest.raises(SystemExit) as done:
        main(["replay", "capture.log", option])
    err = capsys.readouterr().err
    assert done.value.code == 2 and err.count("\n") == 1
    assert err == f"hil replay: error: unrecognized arguments: {option} (see hil replay --help)\n"


def test_socketcan_on_a_kernel_without_can_says_what_to_use_instead(capsys):
    """No AF_CAN here (nor in CI's host): the one line names udp_multicast and virtual."""
    import socket

    from hil.cli import main

    if hasattr(socket, "AF_CAN"):
        try:
            socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
            pytest.skip("this kernel has SocketCAN")
        except OSError:
            pass
    assert main(["monitor", "-i", "socketcan", "-c", "vcan0", "-d", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no SocketCAN (AF_CAN): use -i udp_multicast between processes" in err
