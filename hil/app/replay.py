"""Replay (``hil replay``): the estimator's code path over a python-can capture, as fast as
possible or paced, with metrics when the truth is known."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np

from estimator.core import Estimator, WarmStart
from estimator.evaluate import evaluate
from estimator.node import CsvSink, EstimatorNode, RowCollector
from estimator.rerun_log import open_rerun, rerun_file
from estimator.rows import ROW
from estimator.summary_figure import write_summary_png
from estimator.verdict import Verdict, verdict_for
from hil.app.bus_profile import profile_for
from hil.app.no_estimate import why_no_estimate
from hil.app.pipeline import warm_start_near
from hil.app.reencode import Reencoder
from hil.app.shutdown import StopRequested
from hil.config.filter import FilterConfig
from hil.errors import HilError
from hil.icd.codec import Codec
from hil.icd.profile import BusProfile
from hil.icd.records import AttQuat, AttRate, AttStatus, Mode
from hil.io import jsonout
from hil.io.bus import open_bus
from hil.io.capture import check_capture, paced, read_blocks, read_capture
from hil.io.folders import output_folder, refuse_aliases, write_output
from hil.io.truth_file import read_truth, truth_beside

REPLAY_WRITES = ("estimates.csv", "run.rrd", "summary.json", "summary.png")  # hil.io.folders


def replay_into(
    node: EstimatorNode,
    capture: str | Path,
    *,
    realtime: bool = False,
    speed: float | None = None,
    to_bus: can.BusABC | None = None,
    not_played: frozenset[int] = frozenset(),
    channel_map: dict[str, str] | None = None,
    should_stop: Callable[[], bool] = lambda: False,
    on_progress: Callable[[int], None] | None = None,
    stream: bool = False,
    reencode: Reencoder | None = None,
) -> int:
    """Feed a capture to ``node`` and play it onto ``to_bus``: every frame but those with an ID
    in ``not_played`` and, given a ``channel_map`` (recorded channel → the bus's, as
    canplayer's ``vcan0=can0``), only those recorded on a channel it maps. Returns the number
    of frames read. ``reencode``: play each frame re-encoded into another profile instead."""
    n = 0
    if not realtime and speed is None and to_bus is None:
        for block in read_blocks(capture, stream=stream, should_stop=should_stop):
            if should_stop():
                break
            node.on_block(block)
            n += len(block)
            if on_progress is not None:
                on_progress(n)
        return n
    pace = 1.0 if realtime else speed
    messages = read_capture(capture, stream=stream, should_stop=should_stop)
    for msg in messages if pace is None else paced(messages, pace, should_stop):
        if should_stop():
            break
        if to_bus is not None and msg.arbitration_id not in not_played:
            target = msg.channel if channel_map is None else channel_map.get(str(msg.channel))
            if target is not None:
                msg.channel = target
                for played in [msg] if reencode is None else reencode.frames(msg):
                    try:
                        to_bus.send(played)
                    except can.CanError:
                        node.publish_errors += 1
        node.on_message_received(msg)
        n += 1
        if on_progress is not None and n % 100 == 0:
            on_progress(n)
    return n


def _first_frame(capture: Path) -> None:
    """The capture's first frame read, or its one-line refusal (not a capture, no frame)."""
    frames = read_capture(capture)
    try:
        next(frames, None)
    finally:
        frames.close()


@dataclass(frozen=True)
class Replay:
    summary: dict[str, Any]  # as in summary.json
    frames: int  # read from the capture
    updates: int  # filter updates: rows of estimates.csv
    estimates_published: int
    accuracy: dict[str, Any] | None  # the metrics against the truth, when it is known
    folder: Path
    notes: list[str]  # what the capture's sensors allow, when not everything (sensor_notes)
    stopped_by: str | None  # the signal that ended the replay early (SIGINT, SIGTERM), if one did
    verdict: Verdict  # whether the estimates can be trusted, from the frames alone


def replay_capture(
    capture: Path,
    cfg: FilterConfig,
    *,
    truth_csv: Path | None = None,
    out: Path | None = None,
    force: bool = False,
    realtime: bool = False,
    speed: float | None = None,
    bus_config: dict[str, Any] | None = None,
    rerun_target: str | None = "file",
    warm_start: bool = False,
    echo_estimates: bool = False,
    channel_map: dict[str, str] | None = None,
    on_clock: Callable[[str], None] | None = None,
    on_progress: Callable[[int, float | None], None] | None = None,
    stream: bool = False,
    profile: BusProfile | None = None,
    to_profile: BusProfile | None = None,
) -> Replay:
    """The estimator over ``capture`` into ``out`` (default ``CAPTURE.replay/`` beside it,
    a fresh ``CAPTURE.replay-2`` and so on if taken; an ``out`` not empty only with ``force``, hil.io.folders): estimates.csv,
    run.rrd (by default), summary.json and summary.png.

    ``truth_csv``: the truth for metrics (default: the one beside the capture, if there,
    :func:`hil.io.truth_file.truth_beside`, and a note when found by its old name);
    ``realtime``/``speed``: keep the capture's timing, or X times it; ``bus_config``: also
    play the frames and the new estimates onto that bus (the capture's own estimate frames
    too with ``echo_estimates``; ``channel_map`` as :func:`replay_into`); ``warm_start``: start 10° and
    0.05 deg/s from the truth's first row; ``on_clock``: told once which clock maps the
    frames' stamps to mission time (estimator.core.clock_line); ``on_progress``: told the
    frames read so far and the filter's mission time, every block (or 100 frames, paced);
    ``stream``: the capture may be a FIFO or device (read once, as it comes); ``profile``:
    the bus profile the capture speaks (default the filter's ``[service] profile``, else the ICD);
    ``to_profile``: the profile of the bus the frames and estimates are played to (default the
    capture's: the frames as recorded).
    """
    check_capture(capture, stream=stream)
    truth_note = None
    if truth_csv is None:
        truth_csv, truth_note = truth_beside(capture)
    truth = read_truth(truth_csv) if truth_csv else None
    if warm_start and truth is None:
        raise HilError("--warm-start needs the truth (--truth FILE)")
    default = capture.with_name(capture.name + ".replay")
    inputs = (capture, truth_csv, cfg.source, *(p.path for p in (profile, to_profile) if p is not None))
    folder = out or default
    rrd = rerun_file(rerun_target, folder / "run.rrd")
    planned = [folder / name for name in REPLAY_WRITES if name != "run.rrd"]
    # Every output checked, and the capture's first frame read, before any output is made.
    refuse_aliases([rrd, *planned], inputs)
    if not stream:
        _first_frame(capture)
    out = output_folder(out, default, REPLAY_WRITES, force=force, inputs=inputs)
    codec = (profile or profile_for(None, cfg)).codec
    # Signals are taken from here on: one while the outputs are opened still ends the replay
    # with every file complete.
    with StopRequested() as stop, contextlib.ExitStack() as stack:
        rerun = open_rerun(rerun_target, out / "run.rrd", stop)
        if rerun is not None:
            stack.enter_context(rerun)
        collector = RowCollector()
        csv_sink = stack.enter_context(CsvSink(out / "estimates.csv", cfg.estimate.augmented))
        warm = _warm_from_truth(truth) if warm_start and truth is not None else None
        estimator = Estimator(
            cfg, warm_start=warm, sinks=[collector, csv_sink] + ([rerun.rows] if rerun else [])
        )
        bus = stack.enter_context(open_bus(bus_config)) if bus_config is not None else None
        node = EstimatorNode(
            codec,
            estimator,
            publish=bus.send if bus else None,
            rerun=rerun,
            on_clock=on_clock,
            publish_codec=to_profile.codec if to_profile is not None else None,
        )
        error: str | None = None  # once the estimates are being written, said in summary.json too
        try:
            frames = replay_into(
                node,
                capture,
                realtime=realtime,
                speed=speed,
                to_bus=bus,
                not_played=frozenset() if echo_estimates else estimate_ids(codec),
                channel_map=channel_map,
                should_stop=stop,
                on_progress=None if on_progress is None else lambda n: on_progress(n, estimator.t_s),
                stream=stream,
                reencode=None
                if to_profile is None
                else Reencoder(codec, to_profile.codec, keep_estimates=echo_estimates),
            )
        except HilError as exc:  # a capture cut or corrupt: the frames before it were used
            error, frames = str(exc), node.receiver.stats.received
        rows = collector.array()
        acc = None
        t_rows = rows[:, ROW.t_s] if len(rows) else rows
        covered = truth_coverage(t_rows, truth["t_s"]) if truth is not None and len(rows) else 1.0
        if covered < MIN_TRUTH_COVERAGE:
            assert truth is not None
            error = error or (
                f"{truth_csv}: the truth covers mission time {truth['t_s'][0]:g}–{truth['t_s'][-1]:g} s, "
                f"the estimates {t_rows[0]:g}–{t_rows[-1]:g} s ({100 * covered:.0f} % of them): no metrics "
                "(this capture's truth? the clock or the mission start?)"
            )
        elif truth is not None and len(rows):
            try:
                acc = evaluate(rows, truth, rerun)
            except (KeyError, IndexError, ValueError) as exc:  # a truth that cannot be used
                error = error or f"{truth_csv}: no metrics against this truth ({type(exc).__name__}: {exc})"
                truth = None  # nor drawn
    sensors = node.receiver.stats.accepted_by_record
    sensors_said = sensor_notes(sensors.get("GYRO_RATE", 0), sensors.get("MAG_FIELD", 0))
    rx = node.receiver.stats
    if rx.received and rx.rejected.get("unknown_id", 0) == rx.received:  # not one frame of the profile's
        sensors_said[:1] = [
            f"none of its {rx.received} frames is a message of the bus profile {codec.name} "
            "(is it the boards' profile? --profile, docs/bus-profiles.md)"
        ]
    if not sensors.get("MAG_FIELD", 0) and not stop.requested:
        error = error or f"{capture}: {sensors_said[0]}"
    verdict = verdict_for(rows, node.estimator.counts, cfg, sensors)
    if verdict.empty and not stop.requested:
        faults = node.estimator.published  # with no row, each one was a FAULT
        why = (
            f"{faults} estimates published, every one a FAULT: no valid state (an orbit beyond its table?)"
            if faults and not len(rows)
            else why_no_estimate(node.estimator, rx)
        )
        error = error or f"{capture}: no estimate at all: {why}"
    notes = (
        ([truth_note] if truth_note else []) + sensors_said + filter_notes(rows, node.estimator.counts, cfg)
    )
    interrupted = stop.signal_name if stop.requested else None
    summary = {
        "capture": str(capture),
        "frames": frames,
        "error": error,
        # A replay stopped early: its metrics and verdict are of the part it read.
        "interrupted": interrupted is not None,
        "stopped_by": interrupted,
        "stopped_at_s": node.estimator.t_s if interrupted else None,
        "verdict": verdict.as_dict(),
        "notes": notes,
        "truth": str(truth_csv) if truth_csv else None,
        "filter": cfg.source,
        "profile": str(profile.path) if profile is not None else cfg.service.profile or "icd",
        **({**acc.as_dict(), "partial": interrupted is not None} if acc else {}),
        "bus": node.stats(),
        "files": {
            "estimates": str(out / "estimates.csv"),
            "rrd": str(out / "run.rrd") if rerun else None,
            "summary_png": str(out / "summary.png"),
        },
    }
    write_output(out / "summary.json", jsonout.dumps(summary) + "\n")
    write_summary_png(
        out / "summary.png", rows, truth, f"hil replay {capture.name} ({Path(cfg.source).name})"
    )
    if error is not None:
        raise HilError(error)  # after summary.json, which has it
    return Replay(
        summary,
        frames,
        len(rows),
        node.estimator.published,
        acc.as_dict() if acc else None,
        out,
        notes,
        interrupted,
        verdict,
    )


MIN_TRUTH_COVERAGE = 0.9  # of the estimates' span: less, and the truth is another run's


def truth_coverage(t_rows_s: np.ndarray, t_truth_s: np.ndarray) -> float:
    """The share of the estimates' span of mission time that the truth's span covers."""
    span = t_rows_s[-1] - t_rows_s[0]
    inside = min(t_rows_s[-1], t_truth_s[-1]) - max(t_rows_s[0], t_truth_s[0])
    if span <= 0:
        return 1.0 if t_truth_s[0] <= t_rows_s[0] <= t_truth_s[-1] else 0.0
    return float(max(0.0, inside) / span)


def estimate_ids(codec: Codec) -> frozenset[int]:
    """The IDs of the estimate frames (ATT_*): a capture's own are not played again by default,
    or a flight computer would see each estimate twice."""
    return frozenset(codec.frame_id(t) for t in (AttQuat, AttRate, AttStatus) if codec.carries(t))


def sensor_notes(gyro_frames: int, mag_frames: int) -> list[str]:
    """What a capture's sensors allow, in words, from the frames of each accepted."""
    if not mag_frames:
        if gyro_frames:
            return [
                f"no MAG_FIELD frames ({gyro_frames} GYRO_RATE): the attitude cannot be estimated "
                "from the gyro alone"
            ]
        return ["no GYRO_RATE or MAG_FIELD frames accepted: nothing to estimate from"]
    if not gyro_frames:
        return [
            f"no GYRO_RATE frames ({mag_frames} MAG_FIELD): magnetometer only, the rates from "
            "the dynamics model (docs/accuracy.md, magnetometer only)"
        ]
    return []


def filter_notes(rows: np.ndarray, counts: Mapping[str, int], cfg: FilterConfig) -> list[str]:
    """What a replay's estimates say about the filter file, in words: a filter that never reaches
    TRACKING over a capture is most often one whose model is not these boards' or orbit; a gyro
    whose turn is not the field's, one whose units, axes or calibration are not the gyro's."""
    notes = []
    disagreed = counts.get("gyro_field_disagreements", 0)
    if disagreed:
        notes.append(
            f"the gyro and the field disagreed over {disagreed} intervals of "
            f"{cfg.service.gyro_field_interval_s:g} s (MEAS_IMPLAUSIBLE, DEGRADED while they do): "
            f"are the gyro's units, axes and calibration in {Path(cfg.source).name} the board's? "
            "(docs/reliability.md, defences)"
        )
    if not len(rows) or (rows[:, ROW.mode] == Mode.TRACKING).any():
        return notes
    resets = counts.get("divergence_resets", 0) + counts.get("divergence_restarts", 0)
    return [
        *notes,
        f"the filter never reached TRACKING (1-σ below {cfg.service.track_sigma_deg:g}°; {resets} "
        f"divergence resets): are the orbit, field and calibration of {Path(cfg.source).name} "
        "these boards'? (docs/cli.md, filter files)",
    ]


def _warm_from_truth(truth: dict[str, np.ndarray]) -> WarmStart:
    """The demo's warm start, about the truth file's first row."""
    q = np.array([truth[f"q{i}"][0] for i in range(4)])
    w = np.array([truth[f"omega_{a}_rad_s"][0] for a in "xyz"])
    return warm_start_near(float(truth["t_s"][0]), q, w)
