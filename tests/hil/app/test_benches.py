"""Lab benches: captures with no OBC_TIME (mission time from the bus stamps), with one
sensor only, and replayed onto a bus."""

from __future__ import annotations

import itertools
import json
import shutil

import can
import numpy as np
import pytest
from helpers import emulate_to_capture

from estimator.metrics import convergence_time_s, errors_against_truth
from estimator.rows import read_rows
from hil.app.replay import estimate_ids, replay_capture
from hil.cli import main
from hil.config.filter import load_filter
from hil.config.scenario import with_overrides
from hil.icd.records import AttQuat, GyroRate, MagField, ObcTime
from hil.io.truth_file import truth_paths
from hil.resources import DEFAULT_FILTER

OFFSET_S, DRIFT = 4321.0, 100e-6  # a bench PC's clock: a few thousand seconds off, 100 ppm fast


@pytest.fixture(scope="module")
def capture(seed, codec, tmp_path_factory):
    sc = with_overrides(seed, simulation={"duration_s": 1200.0})
    _, path, truth = emulate_to_capture(sc, codec, tmp_path_factory.mktemp("bench"), "bench")
    return path, truth


def _rewrite(src, dst, keep, stamp=lambda t: t):
    """``src``'s frames that ``keep`` accepts, restamped, into ``dst`` (python-can's writer)."""
    with can.LogReader(str(src)) as reader, can.Logger(str(dst)) as writer:
        for msg in reader:
            if keep(msg):
                writer.on_message_received(_restamped(msg, stamp(msg.timestamp)))
    return dst


def _first_stamp(path) -> float:
    with can.LogReader(str(path)) as reader:
        return float(next(iter(reader)).timestamp)


def _restamped(msg: can.Message, t: float) -> can.Message:
    return can.Message(
        timestamp=t,
        arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id,
        data=msg.data,
        channel=msg.channel,
    )


def _rms_after_convergence(folder, truth):
    err = errors_against_truth(read_rows(folder / "estimates.csv"), truth)
    t_conv = convergence_time_s(err.t_s, err.attitude_deg)
    after = err.t_s > t_conv
    return t_conv, float(np.sqrt(np.mean(err.attitude_deg[after] ** 2)))


def test_a_capture_without_obc_time_converges_as_the_original(capture, codec, tmp_path):
    path, truth = capture
    ids = {codec.frame_id(t) for t in (ObcTime,)}
    t0 = _first_stamp(path)
    bench = _rewrite(
        path,
        tmp_path / "noobc.log",
        lambda m: m.arbitration_id not in ids,
        lambda t: OFFSET_S + (t - t0) * (1 + DRIFT),
    )
    cfg = load_filter(DEFAULT_FILTER)
    said = []
    replay_capture(path, cfg, truth_csv=truth_paths(path)[0], out=tmp_path / "a", rerun_target=None)
    replay_capture(bench, cfg, out=tmp_path / "b", rerun_target=None, on_clock=said.append)
    t_a, rms_a = _rms_after_convergence(tmp_path / "a", truth)
    t_b, rms_b = _rms_after_convergence(tmp_path / "b", truth)
    assert np.isfinite(t_a) and np.isfinite(t_b), (t_a, t_b)
    assert t_b < 600.0 and rms_b <= 1.5 * rms_a, (t_a, rms_a, t_b, rms_b)
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert summary["bus"]["clock"]["source"] == "bus"
    assert summary["bus"]["clock"]["first_sensor_stamp_s"] == pytest.approx(OFFSET_S, abs=1.0)
    assert len(said) == 1 and "bus timestamps" in said[0]
    original = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert original["bus"]["clock"] == {"source": "obc"}


def test_a_gyro_only_capture_says_so_in_one_line(capture, codec, tmp_path, capsys):
    path, _ = capture
    mag = codec.frame_id(MagField)
    gyro_only = _rewrite(path, tmp_path / "gyro.log", lambda m: m.arbitration_id != mag)
    assert main(["replay", str(gyro_only), "-o", str(tmp_path / "out"), "--rerun", "none"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].endswith("the attitude cannot be estimated from the gyro alone"), err
    assert "Traceback" not in "\n".join(err)
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["notes"]


def test_a_magnetometer_only_capture_estimates_from_the_dynamics(capture, codec, tmp_path):
    path, truth = capture
    gyro = codec.frame_id(GyroRate)
    mag_only = _rewrite(path, tmp_path / "mag.log", lambda m: m.arbitration_id != gyro)
    for src, dst in zip(truth_paths(path), truth_paths(mag_only), strict=True):
        shutil.copy(src, dst)
    done = replay_capture(mag_only, load_filter(DEFAULT_FILTER), out=tmp_path / "out", rerun_target=None)
    assert done.notes and "magnetometer only" in done.notes[0]
    assert done.summary["bus"]["estimator"]["magnetometer_only_starts"] == 1
    t_conv, rms = _rms_after_convergence(tmp_path / "out", truth)
    assert t_conv < 600.0 and rms < 1.0, (t_conv, rms)


def _played(capture, tmp_path, name, **kwargs):
    """Replay ``capture`` onto a fresh virtual channel; what a listener there received."""
    channel = f"bench-{name}-{id(tmp_path)}"
    with can.Bus(interface="virtual", channel=channel, preserve_timestamps=True) as listener:
        done = replay_capture(
            capture,
            load_filter(DEFAULT_FILTER),
            out=tmp_path / name,
            rerun_target=None,
            bus_config={"interface": "virtual", "channel": channel},
            speed=1000.0,
            **kwargs,
        )
        got = []
        while (msg := listener.recv(0.2)) is not None:
            got.append(msg)
    return done, got


def test_to_bus_puts_each_estimate_on_the_bus_exactly_once(capture, codec, tmp_path):
    path, _ = capture
    t0 = _first_stamp(path)
    short = _rewrite(path, tmp_path / "short.log", lambda m: m.timestamp < t0 + 150.0)
    quat = codec.frame_id(AttQuat)
    done, got = _played(short, tmp_path, "first")
    assert done.estimates_published > 100
    assert sum(m.arbitration_id == quat for m in got) == done.estimates_published
    # what went on the bus, recorded (a capture with its estimates in it, as a demo's), replayed
    with can.Logger(str(tmp_path / "with-estimates.log")) as writer:
        for msg in got:
            writer.on_message_received(msg)
    again, got_again = _played(tmp_path / "with-estimates.log", tmp_path, "again")
    seqs = [m.data[6] for m in got_again if m.arbitration_id == quat]
    assert len(seqs) == again.estimates_published > 100
    assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(seqs))  # each SEQ once
    echoed, got_echoed = _played(tmp_path / "with-estimates.log", tmp_path, "echo", echo_estimates=True)
    recorded = done.estimates_published
    assert sum(m.arbitration_id == quat for m in got_echoed) == recorded + echoed.estimates_published


def test_a_channel_map_plays_only_the_channels_it_maps(capture, codec, tmp_path):
    path, _ = capture
    t0 = _first_stamp(path)
    short = _rewrite(path, tmp_path / "short.log", lambda m: m.timestamp < t0 + 20.0)
    with can.LogReader(str(short)) as reader:
        frames = list(reader)
    (only,) = {str(m.channel) for m in frames}
    _, got = _played(short, tmp_path, "mapped", channel_map={only: "can7"})
    _, none = _played(short, tmp_path, "unmapped", channel_map={"elsewhere": "can7"})
    estimates = estimate_ids(codec)
    assert sum(m.arbitration_id not in estimates for m in got) == len(frames)
    assert [m for m in none if m.arbitration_id not in estimates] == []  # only the new estimates
