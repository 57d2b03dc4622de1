"""The command line's one dialect: every option says its default, the bus options are
python-can's, and `--version` names the versions."""

from __future__ import annotations

import argparse

import can
import can.cli
import pytest

from hil.cli import SUBCOMMANDS, build_parser, main


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    (sub,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {name: p.complete() for name, p in sub.choices.items()}


def _options_without_default(p: argparse.ArgumentParser) -> list[str]:
    """Options whose help does not say their default: every option that takes a value must,
    in its own words or by the formatter's "(default: …)"; flags are off unless given."""
    formatter = p._get_formatter()
    missing = []
    for action in p._actions:
        if not action.option_strings or action.nargs == 0 or action.default is argparse.SUPPRESS:
            continue
        if action.required:
            continue  # positionals, flags (store_true, help, version), python-can's unset-by-default
        text = formatter._get_help_string(action) % {"default": action.default, "prog": p.prog}
        if "default" not in text:
            missing.append(action.option_strings[-1])
    return missing


def test_every_subcommand_is_there():
    assert set(_subparsers()) == {m.__name__.rsplit(".", 1)[-1].replace("_", "-") for m in SUBCOMMANDS}


@pytest.mark.parametrize("name", sorted(_subparsers()))
def test_every_option_shows_its_default(name):
    p = _subparsers()[name]
    assert _options_without_default(p) == [], name
    text = p.format_help()
    assert "``" not in text
    assert "exit status" in text


def test_the_faults_duration_default_is_the_one_used():
    from hil.app.reliability import DURATION_S

    assert f"(default: {DURATION_S:g} s)" in " ".join(_subparsers()["faults"].format_help().split())


def test_a_missing_default_is_caught():
    p = argparse.ArgumentParser()
    p.add_argument("--x", type=int, help="an x")
    p.add_argument("--y", type=int, help="a y (default: none)")
    assert _options_without_default(p) == ["--x"]


def test_the_bus_options_are_python_can_s():
    p = _subparsers()["estimate"]
    args = p.parse_args(
        [
            "-i",
            "virtual",
            "-c",
            "x",
            "--fd",
            "--data-bitrate",
            "2000000",
            "--bus-kwargs",
            "receive_own_messages=True",
            "--can-filter",
            "0A0:7F0",
            "0B0~7FF",
        ]
    )
    from hil.cli.common import bus_config_from_args

    config = bus_config_from_args(args)
    assert config["interface"] == "virtual" and config["channel"] == "x"
    assert config["fd"] is True and config["data_bitrate"] == 2_000_000
    assert config["receive_own_messages"] is True
    assert config["can_filters"] == [
        {"can_id": 0x0A0, "can_mask": 0x7F0, "extended": False},
        {"can_id": 0x0B0 | 0x20000000, "can_mask": 0x7FF, "extended": False},  # CAN_INV_FILTER
    ]
    # python-can's own parser reads ID:MASK the same way (its ID~MASK drops the mask)
    theirs = argparse.ArgumentParser()
    can.cli.add_bus_arguments(theirs, filter_arg=True)
    ns = theirs.parse_args(["--filter", "0A0:7F0"])
    assert [{**f, "extended": False} for f in ns.can_filters] == config["can_filters"][:1]


def test_a_bad_can_filter_is_one_line(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["estimate", "-i", "virtual", "--can-filter", "zz"])
    assert exc.value.code == 2
    assert "expected ID:MASK or ID~MASK" in capsys.readouterr().err


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("hil ") and f"python-can {can.__version__}" in out


def test_the_top_level_help_does_not_import_python_can():
    import subprocess
    import sys

    code = "import sys; from hil.cli import build_parser; build_parser().format_help(); print('can' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_a_truth_before_the_captures_does_not_swallow_them():
    args = build_parser().parse_args(["tune", "-t", "a.truth.csv", "a.log", "b.log", "-t", "b.truth.csv"])
    assert [p.name for p in args.captures] == ["a.log", "b.log"]
    assert [p.name for p in args.truth] == ["a.truth.csv", "b.truth.csv"]
