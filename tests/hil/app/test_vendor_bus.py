"""A vendor's bus through a profile (profiles/example-vendor.toml): 29-bit identifiers, a
big-endian gyro in deg/s and a little-endian magnetometer in mG in other axes, temperatures in
K and °C in one message, 4-bit counters, no CRC and no mission-time message. Its frames are
packed by cantools' own encoder (tests/profile_reencode.py) from the foreign captures, so the
profile path is checked against an encoder that is not the project's."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from helpers import FOREIGN, foreign_filter, foreign_truth
from profile_reencode import icd_crc, icd_to_vendor, strip_obc

from estimator.metrics import convergence_time_s, errors_against_truth
from estimator.rows import ROW, Q, read_rows
from hil.app.bus_profile import profile_for
from hil.app.replay import replay_capture
from hil.physics.quaternion import attitude_error_deg
from hil.resources import EXAMPLE_VENDOR_PROFILE

VENDOR = EXAMPLE_VENDOR_PROFILE


def _replay(capture, cfg, out, profile=None):
    replay_capture(capture, cfg, out=out, rerun_target=None, profile=profile_for(profile, cfg))
    return read_rows(out / "estimates.csv")


def _after_convergence_rms_deg(rows, truth, after_s: float) -> tuple[float, float]:
    """The run's T_conv, and its RMS of θ after the later of T_conv and ``after_s``."""
    err = errors_against_truth(rows, truth)
    t_conv = convergence_time_s(err.t_s, err.attitude_deg)
    after = err.t_s > max(t_conv, after_s)
    return t_conv, float(np.sqrt(np.mean(err.attitude_deg[after] ** 2)))


@pytest.fixture(scope="module")
def noobc(tmp_path_factory):
    """noobc-600 as the ICD's frames and as the vendor's, both without a mission clock."""
    d = tmp_path_factory.mktemp("vendor")
    strip_obc(FOREIGN / "noobc-600.log", d / "icd.log")
    icd_to_vendor(FOREIGN / "noobc-600.log", d / "vendor.log")
    cfg = foreign_filter("noobc-600")
    # The bus stamps at once on both (a profile without a clock message does so under "auto").
    cfg = dataclasses.replace(cfg, service=dataclasses.replace(cfg.service, clock="bus"))
    return _replay(d / "icd.log", cfg, d / "icd"), _replay(d / "vendor.log", cfg, d / "vendor", VENDOR)


def test_the_vendor_frames_give_the_icd_frames_attitude_within_the_quantisation(noobc):
    icd, vendor = noobc
    assert len(vendor) == len(icd)
    np.testing.assert_allclose(vendor[:, ROW.t_s], icd[:, ROW.t_s], atol=1e-9)  # one clock: the bus stamps
    truth = foreign_truth("noobc-600")
    err = errors_against_truth(icd, truth)
    t_conv = convergence_time_s(err.t_s, err.attitude_deg)
    after = icd[:, ROW.t_s] > t_conv
    between_deg = attitude_error_deg(icd[after][:, Q], vendor[after][:, Q])
    assert np.sqrt(np.mean(between_deg**2)) <= 0.05, np.sqrt(np.mean(between_deg**2))
    assert between_deg.max() > 0.0  # the gyro's steps differ (0.002 deg/s against 2^-14 rad/s)


@pytest.mark.parametrize("name", ["bias-1200", "noobc-600", "sky-1200"])
def test_foreign_captures_in_the_vendor_dialect_keep_their_accuracy(tmp_path, name):
    """RMS of θ over the same span, after the later of the two runs' T_conv: without a clock
    message the vendor's run takes the bus stamps at once where the ICD's waits 2 s for an
    OBC_TIME, and may converge earlier (noobc-600: 80 s against 211 s), its RMS then taken
    over a longer, earlier span."""
    cfg = foreign_filter(name)
    truth = foreign_truth(name)
    icd = _replay(FOREIGN / f"{name}.log", cfg, tmp_path / "icd")
    icd_to_vendor(FOREIGN / f"{name}.log", tmp_path / "vendor.log")
    vendor = _replay(tmp_path / "vendor.log", cfg, tmp_path / "vendor", VENDOR)
    t_conv = max(
        _after_convergence_rms_deg(icd, truth, 0.0)[0], _after_convergence_rms_deg(vendor, truth, 0.0)[0]
    )
    assert t_conv < 600.0
    icd_rms, vendor_rms = (_after_convergence_rms_deg(rows, truth, t_conv)[1] for rows in (icd, vendor))
    assert vendor_rms <= 1.2 * icd_rms, (vendor_rms, icd_rms, t_conv)


def test_a_vendor_capture_plays_to_an_icd_bus_re_encoded(tmp_path):
    """hil replay --profile vendor --to-bus --to-profile icd: a flight computer on the ICD sees
    the vendor's readings as ICD frames (CRC and SEQ its own), and the estimates as the ICD's."""
    import can
    import cantools

    from hil.resources import DEFAULT_DBC, DEFAULT_PROFILE

    with can.LogReader(FOREIGN / "noobc-600.log") as reader, can.Logger(tmp_path / "short.log") as w:
        first_s = None
        for msg in reader:  # the first minute
            first_s = msg.timestamp if first_s is None else first_s
            if msg.timestamp - first_s > 60.0:
                break
            w.on_message_received(msg)
    icd_to_vendor(tmp_path / "short.log", tmp_path / "vendor.log")
    cfg = foreign_filter("noobc-600")
    db = cantools.database.load_file(str(DEFAULT_DBC))
    channel = f"reencode-{tmp_path.name}"
    with can.Bus(interface="virtual", channel=channel) as flight_computer:
        replay_capture(
            tmp_path / "vendor.log",
            cfg,
            out=tmp_path / "out",
            rerun_target=None,
            bus_config={"interface": "virtual", "channel": channel},
            profile=profile_for(VENDOR, cfg),
            to_profile=profile_for(DEFAULT_PROFILE, cfg),
        )
        seen = []
        while (msg := flight_computer.recv(timeout=0.0)) is not None:
            seen.append(msg)
    names = [db.get_message_by_frame_id(m.arbitration_id).name for m in seen]  # every frame an ICD one
    assert {"GYRO_RATE", "MAG_FIELD", "GYRO_HK", "MAG_HK", "ATT_QUAT", "ATT_STATUS"} <= set(names)
    with can.LogReader(tmp_path / "short.log") as reader:
        icd = [db.decode_message(m.arbitration_id, m.data) for m in reader if m.arbitration_id == 0x0A0]
    played = [(m, db.decode_message(m.arbitration_id, m.data)) for m in seen if m.arbitration_id == 0x0A0]
    assert len(played) == len(icd)
    assert all(m.data[7] == icd_crc(m.arbitration_id, m.data) for m in seen)  # the ICD's own CRC
    for (_, values), original in zip(played, icd, strict=True):  # in the capture's order
        for axis in "XYZ":  # within the vendor's half step (0.001 deg/s) and the ICD's half step
            assert (
                abs(values[f"RATE_{axis}"] - original[f"RATE_{axis}"]) <= np.radians(0.001) + 2**-15 + 1e-12
            )


def test_tuning_from_the_vendor_frames_finds_the_boards_true_noise_as_from_the_icds(tmp_path):
    """hil tune --profile, from the frames alone (nll): the gyro's and the magnetometer's σ
    within 10 % of the noise the foreign simulator's boards really have (its JSON's sg_true,
    sm_true), from the ICD's frames and from the vendor's, starting 3 times off."""
    import json

    from helpers import foreign_filter_file

    from hil.app.tuning import tune_captures
    from hil.config.filter import load_filter

    spec = json.loads((FOREIGN / "noobc-600.json").read_text())
    off = {"gyro.noise_rad_s": 3.0 * spec["sg_true"], "mag.noise_ut": spec["sm_true"] * 1e6 / 3.0}
    filter_path = foreign_filter_file("noobc-600", tmp_path / "noobc.toml", values=off)
    icd_to_vendor(FOREIGN / "noobc-600.log", tmp_path / "vendor.log")
    found = {}
    for name, capture, profile in (
        ("icd", FOREIGN / "noobc-600.log", None),
        ("vendor", tmp_path / "vendor.log", VENDOR),
    ):
        done = tune_captures(
            [capture],
            filter_path,
            objective="nll",
            params="r_gyro,r_mag",
            method="nelder-mead",
            burn_in_s=200.0,
            out=tmp_path / name,
            local_workers=2,
            profile=profile,
        )
        found[name] = done.summary["best"]
        written = load_filter(done.folder / "filter.toml").service.profile  # the tuned file reads them too
        assert written == ("" if profile is None else str(profile.resolve())), written
    for name, values in found.items():
        assert values["gyro.noise_rad_s"] == pytest.approx(spec["sg_true"], rel=0.10), (name, values)
        assert values["mag.noise_ut"] == pytest.approx(spec["sm_true"] * 1e6, rel=0.10), (name, values)


def test_a_filter_file_names_its_bus_profile_and_the_command_line_wins(tmp_path):
    """[service] profile, beside the filter file: hil replay reads the vendor's frames with
    it; --profile profiles/icd.toml overrides it (and then nothing is the ICD's: refused, with
    a hint at the profile); clock = "obc" on a profile without a clock message is refused."""
    import shutil
    import tomllib

    from helpers import foreign_filter_file, run_hil

    from estimator.tune_output import toml_sections
    from hil.resources import DEFAULT_PROFILE

    for name in ("example-vendor.toml", "example-vendor.dbc"):
        shutil.copy(VENDOR.parent / name, tmp_path / name)
    path = foreign_filter_file("noobc-600", tmp_path / "f.toml")
    data = tomllib.loads(path.read_text())
    data["service"]["profile"] = "example-vendor.toml"
    path.write_text("\n".join(toml_sections(data)) + "\n")
    icd_to_vendor(FOREIGN / "noobc-600.log", tmp_path / "vendor.log")
    done = run_hil(  # the first hil process may compile the kernels
        "replay", tmp_path / "vendor.log", "-f", path, "--rerun", "none", "-o", tmp_path / "a", timeout_s=900
    )
    assert done.rc == 0, done.err
    assert len(read_rows(tmp_path / "a" / "estimates.csv")) > 10_000
    refused = run_hil(
        "replay",
        tmp_path / "vendor.log",
        "-f",
        path,
        "--profile",
        DEFAULT_PROFILE,
        "--rerun",
        "none",
        "-o",
        tmp_path / "b",
    )
    obc = run_hil("replay", tmp_path / "vendor.log", "-f", path, "--clock", "obc", "-o", tmp_path / "c")
    obc.one_line_error("replay", 'service.clock = "obc" (or --clock obc) needs a mission-time message')
    line = refused.one_line_error(
        "replay", "is a message of the bus profile icd (is it the boards' profile? --profile"
    )
    assert "none of its 15603 frames" in line
