"""The emulator's faults, on a real virtual bus: each one does to the frames what it says,
the receiver's checks catch the ones that break the bus contract, and nothing else changes."""

import dataclasses
import time

import can
import numpy as np
import pytest
from helpers import emulate_to_capture

from hil.config.faults import FAULT_KINDS, Fault, parse_fault
from hil.config.scenario import scenario_from_dict, with_overrides
from hil.errors import ScenarioError
from hil.icd.crc import e2e_crc
from hil.icd.receiver import Receiver
from hil.icd.records import GyroHk, GyroRate, MagField

GYRO, GYRO_HK, MAG, MAG_HK = 0x0A0, 0x0A1, 0x0B0, 0x0B1


def capture(sc, codec, tmp_path, *faults):
    """The frames of ``sc`` with ``faults``, as a recording of a virtual bus reads them back;
    and the truth."""
    sc = dataclasses.replace(sc, faults=tuple(faults))
    _, path, truth = emulate_to_capture(sc, codec, tmp_path, f"cap-{time.monotonic_ns()}")
    msgs = list(can.LogReader(path))
    t0 = msgs[0].timestamp  # the first OBC_TIME, at mission time 0 (no fault touches the OBC's frames)
    for m in msgs:
        m.timestamp = round(m.timestamp - t0, 6)  # stamps as mission times, comparable across runs
    return msgs, truth


def key(msg):
    return (msg.timestamp, msg.arbitration_id, bytes(msg.data))


def in_window(msgs, ids, start, end):
    return [m for m in msgs if m.arbitration_id in ids and start <= m.timestamp < end]


@pytest.fixture(scope="module")
def short(seed):
    return with_overrides(seed, simulation={"duration_s": 60.0})


@pytest.fixture(scope="module")
def clean(short, codec, tmp_path_factory):
    return capture(short, codec, tmp_path_factory.mktemp("clean"))[0]


def test_faults_outside_their_window_change_no_frame(short, codec, tmp_path, clean):
    """The faults draw from their own random stream: with every kind configured but no
    window open, the frames are bit-identical to a clean run."""
    idle = [
        Fault(kind=k, start_s=1e6, end_s=2e6, probability=0.5, magnitude=1.0)
        for k in FAULT_KINDS
        if k != "bus_off"  # SocketCAN's, not the frames'
    ]
    faulted, _ = capture(short, codec, tmp_path, *idle)
    assert list(map(key, faulted)) == list(map(key, clean))


def test_random_loss_drops_that_share_of_one_sensor_s_frames_in_its_window(short, codec, tmp_path, clean):
    faulted, _ = capture(
        short, codec, tmp_path, Fault(kind="loss", sensor="gyro", start_s=10, end_s=50, probability=0.3)
    )
    before = {key(m) for m in in_window(clean, (GYRO, GYRO_HK), 10, 50)}
    after = {key(m) for m in in_window(faulted, (GYRO, GYRO_HK), 10, 50)}
    assert after < before
    n = len(before)  # 440 frames: the share lost is 0.3 ± 0.07 at 3σ
    assert abs((n - len(after)) / n - 0.3) < 3 * np.sqrt(0.3 * 0.7 / n)
    outside = set(map(key, clean)) - before
    assert outside <= set(map(key, faulted))  # every other frame, the magnetometer's too, is there


def test_a_silent_sensor_sends_nothing_in_its_window_and_the_receiver_counts_the_gap(
    short, codec, tmp_path, clean
):
    faulted, _ = capture(short, codec, tmp_path, Fault(kind="silent", sensor="mag", start_s=20, end_s=30))
    assert in_window(faulted, (MAG, MAG_HK), 20, 30) == []
    assert len(in_window(clean, (MAG,), 20, 30)) == 100
    rx = Receiver(codec)
    for m in faulted:
        rx.accept(m)
    assert rx.stats.lost["MAG_FIELD"] == 100 and rx.stats.lost["MAG_HK"] == 10


def test_a_stuck_sensor_repeats_one_reading_with_valid_frames(short, codec, tmp_path, clean):
    faulted, _ = capture(short, codec, tmp_path, Fault(kind="stuck", sensor="gyro", start_s=15, end_s=25))
    rx = Receiver(codec)
    recs = [(m, rx.accept(m)) for m in faulted]
    assert sum(rx.stats.rejected.values()) == 0 and not rx.stats.lost
    stuck = [r for m, r in recs if isinstance(r, GyroRate) and 15 <= m.timestamp < 25]
    assert len(stuck) == 100 and len({r.rate_rad_s for r in stuck}) == 1
    assert [r.seq for r in stuck] == [(stuck[0].seq + k) % 256 for k in range(100)]


def test_spikes_add_their_magnitude_to_readings_that_stay_valid(short, codec, tmp_path, clean):
    spike = Fault(kind="spike", sensor="mag", start_s=5, end_s=55, probability=0.1, magnitude=20.0)
    faulted, _ = capture(short, codec, tmp_path, spike)
    dec = Receiver(codec), Receiver(codec)
    a = [r for r in map(dec[0].accept, clean) if isinstance(r, MagField)]
    b = [r for r in map(dec[1].accept, faulted) if isinstance(r, MagField)]
    assert len(a) == len(b) and sum(dec[1].stats.rejected.values()) == 0
    diffs = np.array([np.subtract(y.field_ut, x.field_ut) for x, y in zip(a, b, strict=True)])
    hit = np.any(diffs != 0, axis=1)
    np.testing.assert_allclose(diffs[hit], 20.0, atol=0.005)  # one LSB of 0.005 µT
    assert 25 < hit.sum() < 75  # 500 frames in the window at 10 %


@pytest.mark.parametrize(
    "kind, reason",
    [
        ("bitflip", "bad_crc"),
        ("wrong_dlc", "wrong_dlc"),
        ("duplicate", "repeated_seq"),
        ("late", "out_of_order"),
    ],
)
def test_frames_that_break_the_contract_are_caught_by_the_receiver(
    short, codec, tmp_path, clean, kind, reason
):
    """A bit flipped in a payload (CRC-8 detects every single-bit error), a wrong length, a
    duplicated frame and a frame delayed by 0.35 s (three SEQs behind when it arrives): each
    is rejected for its reason, one for one, and the others pass."""
    fault = Fault(kind=kind, sensor="gyro", start_s=5, end_s=55, probability=0.05, magnitude=0.35)
    faulted, _ = capture(short, codec, tmp_path, fault)
    rx = Receiver(codec)
    for m in faulted:
        rx.accept(m)
    n_hit = rx.stats.rejected[reason]
    assert 5 < n_hit < 45  # 550 gyro frames in the window at 5 %
    assert dict(rx.stats.rejected) == {reason: n_hit}
    if kind == "bitflip":
        flipped = set(map(key, faulted)) - set(map(key, clean))
        assert len(flipped) == n_hit
        for m in faulted:
            if key(m) in flipped:
                twin = next(
                    c for c in clean if c.arbitration_id == m.arbitration_id and c.timestamp == m.timestamp
                )
                bits = sum(bin(x ^ y).count("1") for x, y in zip(m.data, twin.data, strict=True))
                assert bits == 1 and e2e_crc(m.arbitration_id, m.data[:7]) != m.data[7]
    if kind in ("bitflip", "wrong_dlc", "late"):
        assert rx.stats.lost.get("GYRO_RATE", 0) + rx.stats.lost.get("GYRO_HK", 0) == n_hit


def test_a_temperature_excursion_heats_the_board_and_its_true_drift(short, codec, tmp_path, clean):
    """+40 °C on the gyro board for 20 s: its GYRO_HK reports it, and the truth's drift
    follows the drift polynomial at the hotter temperature."""
    faulted, truth = capture(
        short, codec, tmp_path, Fault(kind="temperature", sensor="gyro", start_s=20, end_s=40, magnitude=40.0)
    )
    rx_a, rx_b = Receiver(codec), Receiver(codec)
    hk_a = [r for r in map(rx_a.accept, clean) if isinstance(r, GyroHk)]
    hk_b = [r for r in map(rx_b.accept, faulted) if isinstance(r, GyroHk)]
    rise = np.array([b.temp_degc - a.temp_degc for a, b in zip(hk_a, hk_b, strict=True)])
    inside = np.array([20 <= b.timestamp_s - hk_b[0].timestamp_s < 40 for b in hk_b])
    np.testing.assert_allclose(rise[inside], 40.0, atol=0.5)  # the boards' temperature noise
    np.testing.assert_allclose(rise[~inside], 0.0, atol=0.5)
    t = truth["t_s"]
    hot = (t >= 20) & (t < 40)
    c = np.asarray(short.gyro.alpha_coeffs_rad_s)
    dt = truth["temp_gyro_degc"][hot] - short.gyro.alpha_ref_temp_degc
    expected = sum(np.outer(dt**k, c[k]) for k in range(len(c)))
    drift = np.column_stack([truth[f"gyro_drift_{a}_rad_s"][hot] for a in "xyz"])
    np.testing.assert_allclose(drift, expected, rtol=1e-9, atol=1e-15)
    assert truth["temp_gyro_degc"][hot].min() > truth["temp_gyro_degc"][~hot].max() + 20


def test_faults_from_a_scenario_file_and_from_the_command_line(seed):
    doc = {"faults": [{"kind": "spike", "sensor": "gyro", "probability": 0.01, "magnitude": 0.5}]}
    base = dataclasses.asdict(seed)  # the seed scenario as a document, plus a [[faults]] table
    base.pop("source"), base.pop("faults")
    sc = scenario_from_dict({**base, **doc}, "x.toml")
    assert sc.faults == (Fault(kind="spike", sensor="gyro", probability=0.01, magnitude=0.5),)
    assert parse_fault("late:sensor=mag,magnitude=0.3") == Fault(kind="late", sensor="mag", magnitude=0.3)
    with pytest.raises(ScenarioError, match=r"x.toml: faults\[0\].kind: expected one of"):
        scenario_from_dict({**base, "faults": [{"kind": "gremlin"}]}, "x.toml")
    with pytest.raises(
        ScenarioError, match=r"--fault spike:probability=2: fault.probability: expected a number in \[0, 1\]"
    ):
        parse_fault("spike:probability=2")
    with pytest.raises(ValueError, match="expected key=value"):
        parse_fault("spike:oops")


def test_hil_emulate_takes_faults_on_its_command_line(tmp_path, capsys):
    from hil.cli import main

    rec = tmp_path / "f.log"
    assert (
        main(
            ["emulate", "-i", "virtual", "-d", "5", "--fault", "silent:sensor=mag,start_s=1", "-r", str(rec)]
        )
        == 0
    )
    ids = [m.arbitration_id for m in can.LogReader(str(rec))]
    assert ids.count(MAG) == 10 and ids.count(GYRO) == 51  # the magnetometer's first second only
    capsys.readouterr()
    assert main(["emulate", "-i", "virtual", "-d", "5", "--fault", "gremlin"]) == 2
    err = capsys.readouterr().err.strip()
    assert (
        err.startswith("hil emulate: error: --fault gremlin: fault.kind: expected one of") and "\n" not in err
    )
