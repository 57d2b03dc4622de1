"""End to end: emulator → estimator → estimate frames on a virtual bus, replay, rerun, the service."""

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest

from estimator.rows import OMEGA, ROW, ROW_FIELDS, read_estimates
from hil.app.pipeline import run_in_process
from hil.cli import main
from hil.config.filter import load_filter
from hil.config.scenario import with_overrides
from hil.icd.profile import icd_codec
from hil.icd.records import AttQuat, AttRate, AttStatus, Flags, Mode
from hil.io.monitor import BusMonitor
from hil.resources import DEFAULT_FILTER


@pytest.fixture(scope="module")
def live(seed, tmp_path_factory):
    sc = with_overrides(seed, simulation={"duration_s": 200.0})
    return run_in_process(sc, load_filter(), tmp_path_factory.mktemp("live"))


def test_every_frame_reaches_the_estimator_and_an_independent_listener(live):
    est = live.node_stats
    assert est["received"] == est["accepted"] == live.emulation.frames_sent
    listener = live.monitor.receiver.stats
    assert not listener.rejected and not listener.lost
    assert listener.accepted == live.emulation.frames_sent + 3 * est["estimates_published"]


def test_the_estimate_frames_decode_to_the_estimator_s_own_output(live):
    kept = live.monitor.kept
    quats = [r for r in kept if isinstance(r, AttQuat)]
    rates = [r for r in kept if isinstance(r, AttRate)]
    status = [r for r in kept if isinstance(r, AttStatus)]
    assert len(quats) == len(rates) == len(status) == live.node_stats["estimates_published"] > 1500
    assert all(q.seq == r.seq == s.seq for q, r, s in zip(quats, rates, status, strict=True))
    rows = live.rows
    # An estimate is published right after the update of the frame that made it due, so each
    # estimate frame's timestamp is that of one filter row; compare the decoded values with it.
    stamps = {}
    with can.LogReader(live.files.capture) as reader:
        for msg in reader:
            stamps.setdefault(msg.timestamp, len(stamps))
    by_time = {round(t, 6): i for i, t in enumerate(rows[:, ROW.t_s])}
    offset = quats[0].timestamp_s - rows[0, ROW.t_s]
    matched = 0
    for q, r, s in zip(quats, rates, status, strict=True):
        i = by_time.get(round(q.timestamp_s - offset, 6))
        if i is None:
            continue
        matched += 1
        row = rows[i]
        sign = 1.0 if row[ROW.q0] >= 0 else -1.0
        np.testing.assert_allclose(q.qv, sign * row[[ROW.q1, ROW.q2, ROW.q3]], atol=2**-16 + 1e-12)
        np.testing.assert_allclose(r.omega_b_rad_s, row[OMEGA], atol=2**-15)
        assert s.mode == row[ROW.mode]
        assert s.sigma_att_deg == pytest.approx(min(row[ROW.sigma_att_deg], 65.535), abs=0.0005 + 1e-9)
    assert matched > 0.95 * len(quats)
    modes = [s.mode for s in status]
    assert modes[0] == Mode.CONVERGING and modes[-1] == Mode.TRACKING
    assert status[0].flags & Flags.RESET and not status[-1].flags


def test_the_run_converges_from_a_cold_start(live):
    assert live.accuracy is not None and live.accuracy.convergence_time_s < 200


def test_replaying_the_capture_gives_the_live_estimates(live, tmp_path, capsys):
    out = tmp_path / "replay"
    study = ["-f", str(DEFAULT_FILTER)]  # the live run's filter (replay's default is the flight filter)
    assert main(["replay", str(live.files.capture), "--out", str(out), "--rerun", "none", *study]) == 0
    assert "convergence" in capsys.readouterr().out  # the truth beside the capture was found
    replayed, original = read_estimates(out / "estimates.csv"), read_estimates(live.files.estimates)
    assert len(replayed["t_s"]) == len(original["t_s"]) > 3000
    for name in ROW_FIELDS:
        np.testing.assert_array_equal(replayed[name], original[name], err_msg=name)
    assert_a_summary_png(out / "summary.png")
    assert json.loads((out / "summary.json").read_text())["files"]["summary_png"] == str(out / "summary.png")


def assert_a_summary_png(path):
    """A PNG, of the figure's width at 90 dpi and at least three panels' height, neither empty
    nor bloated."""
    from PIL import Image

    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert 20_000 < len(data) < 1_000_000
    with Image.open(path) as image:
        image.verify()
        assert image.size[0] == 900 and image.size[1] > 600


def test_a_replay_without_the_truth_draws_its_summary_png_too(live, tmp_path):
    alone = tmp_path / "alone" / "capture.log"  # no truth file beside it
    alone.parent.mkdir()
    alone.write_bytes(live.files.capture.read_bytes())
    out = tmp_path / "r"
    assert main(["replay", str(alone), "--out", str(out), "--rerun", "none"]) == 0
    assert json.loads((out / "summary.json").read_text())["truth"] is None
    assert_a_summary_png(out / "summary.png")


def test_the_demo_draws_its_summary_png(tmp_path, capsys):
    assert main(["demo", "-d", "60", "--no-rerun", "-o", str(tmp_path / "demo")]) == 0
    assert_a_summary_png(tmp_path / "demo" / "summary.png")


def test_the_rrd_verifies_and_holds_the_expected_entities(live):
    rerun = Path(sys.executable).with_name("rerun")
    done = subprocess.run([str(rerun), "rrd", "verify", str(live.files.rrd)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    import rerun as rr

    entities = set(rr.chunk.RrdReader(str(live.files.rrd)).store().schema().entity_paths())
    expected = {
        "/orbit/estimate",
        "/orbit/estimate/axes",
        "/orbit/estimate/field",
        "/orbit/truth",
        "/rates/measured/x",
        "/rates/estimated/z",
        "/field/y",
        "/errors/attitude_deg",
        "/errors/sigma_att_deg",
        "/errors/rate_deg_s/x",
        "/innovations/mag/x",
        "/nis/mag",
        "/nis/gyro",
        "/bus/accepted",
        "/bus/rejected",
    }
    assert expected <= entities, sorted(expected - entities)
    assert len(rr.chunk.RrdReader(str(live.files.rrd)).blueprints()) == 1


def test_a_silent_magnetometer_makes_the_mode_degraded(live, tmp_path):
    """Drop every MAG_FIELD frame after 150 s from the capture: the estimate goes on from the
    gyro and the model, flagged MAG_STALE and DEGRADED once the timeout has passed."""
    cut = tmp_path / "no-mag.log"
    with can.LogReader(live.files.capture) as reader, can.Logger(str(cut)) as writer:
        first = None
        for msg in reader:
            first = first if first is not None else msg.timestamp
            if msg.arbitration_id == 0x0B0 and msg.timestamp - first > 150.0:
                continue
            if msg.arbitration_id in (0x0C0, 0x0C1, 0x0C2):
                continue
            writer.on_message_received(msg)
    out = tmp_path / "r"
    assert (
        main(  # with the live run's filter
            [
                "replay",
                str(cut),
                "--out",
                str(out),
                "--rerun",
                "none",
                "--truth",
                str(live.files.truth),
                "-f",
                str(DEFAULT_FILTER),
            ]
        )
        == 0
    )
    est = read_estimates(out / "estimates.csv")
    late = est["t_s"] > 152.0
    assert np.all(est["mode"][late] == Mode.DEGRADED)
    assert np.all(est["flags"][late].astype(int) & Flags.MAG_STALE)
    assert np.all(est["mode"][(est["t_s"] > 120) & (est["t_s"] < 150)] == Mode.TRACKING)


def test_the_service_on_a_notifier_estimates_what_the_emulator_sends(tmp_path):
    channel = f"service-{time.monotonic_ns()}"
    codec = icd_codec()
    watcher_bus = can.Bus(interface="virtual", channel=channel)
    watcher = BusMonitor(codec, keep=(AttStatus,))
    notifier = can.Notifier(watcher_bus, [watcher])
    out = tmp_path / "service"
    results = {}
    service = threading.Thread(
        target=lambda: results.setdefault(
            "rc",
            main(
                [
                    "estimate",
                    "-i",
                    "virtual",
                    "-c",
                    channel,
                    "--duration",
                    "8",
                    "--out",
                    str(out),
                    "--rerun",
                    "none",
                    "--record",
                    str(tmp_path / "service.blf"),
                ]
            ),
        )
    )
    service.start()
    try:
        time.sleep(1.0)  # let the service open its bus
        assert main(["emulate", "-i", "virtual", "-c", channel, "--speed", "30", "-d", "90"]) == 0
        service.join(timeout=60)
    finally:
        notifier.stop()
        watcher_bus.shutdown()
    assert results.get("rc") == 0
    stats = json.loads((out / "stats.json").read_text())
    sent = 91 + 901 + 91 + 900 + 90
    assert stats["received"] == stats["accepted"] == sent and not stats["rejected"]
    assert 880 <= stats["estimates_published"] <= 901
    assert len(watcher.kept) == stats["estimates_published"]
    with can.LogReader(tmp_path / "service.blf") as reader:
        ids = [m.arbitration_id for m in reader]
    assert len(ids) == sent + 3 * stats["estimates_published"]


def test_sigterm_stops_the_service_with_every_file_complete(tmp_path):
    out = tmp_path / "svc"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "hil",
            "estimate",
            "-i",
            "virtual",
            "-c",
            "lonely",
            "--out",
            str(out),
            "--record",
            str(tmp_path / "svc.blf"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60
    while not (out / "estimates.csv").exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(0.5)
    proc.send_signal(15)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 2, stderr  # no estimate at all (docs/cli.md, exit statuses)
    assert "received 0 frames" in stdout and "no estimate at all" in stderr
    assert json.loads((out / "stats.json").read_text())["received"] == 0
    rerun = Path(sys.executable).with_name("rerun")
    assert (
        subprocess.run([str(rerun), "rrd", "verify", str(out / "run.rrd")], capture_output=True).returncode
        == 0
    )
    with can.LogReader(tmp_path / "svc.blf") as reader:
        assert list(reader) == []  # a complete, empty BLF file


def test_replay_reads_candump_blf_and_asc_captures_of_one_run_alike(tmp_path):
    """The same seeded emulation recorded three ways replays to the same estimates."""
    results = {}
    for suffix in (".log", ".blf", ".asc"):
        capture = tmp_path / f"run{suffix}"
        assert main(["emulate", "-i", "virtual", "-d", "120", "-r", str(capture)]) == 0
        out = tmp_path / f"replay{suffix}"
        assert main(["replay", str(capture), "--out", str(out), "--rerun", "none"]) == 0
        results[suffix] = read_estimates(out / "estimates.csv")
    reference = results[".log"]
    assert len(reference["t_s"]) > 2000
    for suffix in (".blf", ".asc"):
        for name in ("t_s", "q0", "q1", "q2", "q3", "omega_x_rad_s", "sigma_att_deg"):
            np.testing.assert_allclose(
                results[suffix][name], reference[name], rtol=1e-6, atol=1e-7, err_msg=f"{suffix} {name}"
            )


def test_block_boundaries_do_not_change_the_estimates(live):
    """Replay cuts a capture into blocks for the compiled loop; where the cuts fall (one
    frame each, as the live service takes them, or thousands) must not show in any output."""
    from estimator.core import Estimator
    from estimator.node import EstimatorNode, RowCollector
    from hil.io.capture import read_blocks

    outputs = []
    for size in (1, 97, 4096):
        rows = RowCollector()
        node = EstimatorNode(icd_codec(), Estimator(load_filter(), sinks=[rows]))
        for block in read_blocks(live.files.capture, size):
            node.on_block(block)
        outputs.append(
            (rows.array(), node.estimator.published, node.estimator.counts, node.receiver.stats.as_dict())
        )
    first = outputs[0]
    assert len(first[0]) > 3000 and first[1] > 1000
    for other in outputs[1:]:
        np.testing.assert_array_equal(other[0], first[0])
        assert other[1:] == first[1:]
