"""The reliability figures: random frames through the decoder and the filter, and each
emulator fault's effect on the attitude against the clean run (``hil faults``).

Each case is the seed scenario from a warm start with one fault in a window; the
estimator runs on the emulator's frames through the receiver, exactly as on a bus, and
its attitude error is compared, instant by instant, with the clean run's.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import can
import numpy as np

from estimator.core import Estimator
from estimator.metrics import errors_against_truth
from estimator.node import RowCollector
from estimator.rows import csv_columns
from hil.app.pipeline import warm_start_from_truth
from hil.config.faults import Fault
from hil.config.filter import FilterConfig
from hil.config.scenario import Scenario, with_overrides
from hil.icd.codec import Codec
from hil.icd.profile import icd_codec
from hil.icd.receiver import FrameBlock, Receiver, frames_to_block
from hil.icd.records import AttQuat, AttRate, AttStatus, Kind, Mode
from hil.io.capture import BLOCK_FRAMES
from hil.io.truth_file import TruthInMemory
from sim_bus.emulator import Emulator

RECOVERED_DEG = 0.5  # back within this of the clean run's error, and staying there


def fault_cases(start_s: float, end_s: float) -> dict[str, tuple[Fault, ...]]:
    """One case per fault kind, in the window [start_s, end_s)."""
    w = {"start_s": start_s, "end_s": end_s}
    return {
        "random loss 30 %": (Fault(kind="loss", probability=0.3, **w),),
        "burst loss (all frames, 10 s)": (Fault(kind="loss", start_s=start_s, end_s=start_s + 10.0),),
        "magnetometer silent": (Fault(kind="silent", sensor="mag", **w),),
        "gyro silent": (Fault(kind="silent", sensor="gyro", **w),),
        "magnetometer stuck": (Fault(kind="stuck", sensor="mag", **w),),
        "gyro stuck": (Fault(kind="stuck", sensor="gyro", **w),),
        "gyro spikes 5 %, 0.2 rad/s": (
            Fault(kind="spike", sensor="gyro", probability=0.05, magnitude=0.2, **w),
        ),
        "magnetometer spikes 5 %, 20 µT": (
            Fault(kind="spike", sensor="mag", probability=0.05, magnitude=20.0, **w),
        ),
        "bit flips 10 %": (Fault(kind="bitflip", probability=0.1, **w),),
        "wrong DLC 10 %": (Fault(kind="wrong_dlc", probability=0.1, **w),),
        "duplicates 10 %": (Fault(kind="duplicate", probability=0.1, **w),),
        "late by 0.25 s, 10 %": (Fault(kind="late", probability=0.1, magnitude=0.25, **w),),
        "gyro board +50 °C": (Fault(kind="temperature", sensor="gyro", magnitude=50.0, **w),),
    }


@dataclass(frozen=True)
class CaseResult:
    name: str
    error_after_deg: float  # mean attitude error over the last third of the run
    clean_error_after_deg: float
    max_error_in_fault_deg: float
    recovery_s: float  # from the fault's end until within RECOVERED_DEG of the clean run for good; NaN: never
    counts: dict[str, int]


@dataclass
class Run:
    """One estimator run over a scenario's frames: its rows, the truth, the bus and filter
    counts, and what a flight computer would have received."""

    rows: np.ndarray
    truth: dict[str, np.ndarray]
    counts: dict[str, int]
    garbage_sent: set[tuple[int, float]]  # (identifier, stamp) of the frames the injector garbled
    readings: list[tuple[int, float, bool]]  # every reading the estimator got: id, stamp, used
    invalid_published: int  # out_of_contract frames


def run_case(sc: Scenario, cfg: FilterConfig, codec: Codec) -> tuple[np.ndarray, dict[str, np.ndarray], dict]:
    """The estimator over the scenario's frames (warm start): rows, truth, the bus and filter counts."""
    r = run(sc, cfg, codec)
    return r.rows, r.truth, r.counts


def run(sc: Scenario, cfg: FilterConfig, codec: Codec) -> Run:
    """:func:`run_case`, keeping every reading's fate and checking every estimate published."""
    tap = TruthInMemory()
    rows = RowCollector()
    est = Estimator(cfg, warm_start=warm_start_from_truth(sc, seed=3), sinks=[rows])
    rx = Receiver(codec)
    emulator = Emulator(sc, codec, truth_writer=tap)
    readings: list[tuple[int, float, bool]] = []
    invalid = 0
    batch: list[can.Message] = []

    def feed() -> None:
        nonlocal invalid
        block = frames_to_block(batch)
        dec = rx.accept_block(block)
        out = est.process_block(dec.kind, dec.timestamp_s, dec.values)
        sensor = (dec.kind == Kind.GYRO_RATE) | (dec.kind == Kind.MAG_FIELD)
        used = ~np.isnan(out.frame_t_s[sensor])
        readings.extend(
            zip(block.ids[sensor].tolist(), block.timestamp_s[sensor].tolist(), used.tolist(), strict=True)
        )
        published = [codec.decode(m.arbitration_id, m.data, m.timestamp) for m in out.messages(codec)]
        invalid += out_of_contract(published)
        batch.clear()

    for _, frames in emulator.frames(sc.simulation.duration_s):
        batch += frames
        if len(batch) >= BLOCK_FRAMES:
            feed()
    if batch:
        feed()
    counts = {
        **{k: v for k, v in rx.stats.as_dict()["rejected"].items()},
        **{f"lost_{k}": v for k, v in rx.stats.lost.items()},
        **dict(est.counts),
    }
    garbage = emulator.faults.garbage_sent if emulator.faults is not None else set()
    return Run(rows.array(), tap.truth(), counts, garbage, readings, invalid)


def out_of_contract(published: list) -> int:
    """Published frames a flight computer must not get (ICD, Estimator → bus), in the order
    sent: an ATT_QUAT whose vector part is beyond the unit ball (beyond its rounding), or an
    ATT_QUAT or ATT_RATE sent with a FAULT (the frames just before its ATT_STATUS, same SEQ)."""
    bad = 0
    for i, r in enumerate(published):
        if isinstance(r, AttQuat) and sum(v * v for v in r.qv) > 1.0 + 1e-4:
            bad += 1
        if isinstance(r, AttStatus) and r.mode == Mode.FAULT:
            bad += sum(
                1 for q in published[max(0, i - 2) : i] if isinstance(q, AttQuat | AttRate) and q.seq == r.seq
            )
    return bad


def _feed(est: Estimator, rx: Receiver, block: FrameBlock) -> None:
    dec = rx.accept_block(block)
    est.process_block(dec.kind, dec.timestamp_s, dec.values)


def errors_deg(rows: np.ndarray, truth: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    err = errors_against_truth(rows, truth)
    return err.t_s, err.attitude_deg


def compare(
    name: str, faulted: tuple, clean: tuple, start_s: float, end_s: float, duration_s: float
) -> CaseResult:
    (t, err), (tc, errc) = errors_deg(*faulted[:2]), errors_deg(*clean[:2])
    ref = np.interp(t, tc, errc)
    late = t >= duration_s * 2 / 3
    during = (t >= start_s) & (t < end_s)
    off = np.nonzero(err > ref + RECOVERED_DEG)[0]
    if len(off) == 0 or t[off[-1]] < end_s:
        recovery = 0.0
    elif off[-1] == len(t) - 1:
        recovery = math.nan
    else:
        recovery = float(t[off[-1] + 1] - end_s)
    return CaseResult(
        name,
        float(err[late].mean()),
        float(errc[(tc >= duration_s * 2 / 3)].mean()),
        float(err[during].max()) if during.any() else math.nan,
        recovery,
        faulted[2],
    )


def fault_table(
    sc: Scenario,
    cfg: FilterConfig,
    *,
    duration_s: float = 900.0,
    start_s: float = 300.0,
    end_s: float = 420.0,
    on_case: Callable[[str], None] | None = None,
) -> tuple[list[CaseResult], list[GarbageResult]]:
    """Each fault of :func:`fault_cases` in [start_s, end_s), then valid-CRC garbage on each
    of GARBAGE_SHARES of the sensor frames there, against the clean run."""
    codec = icd_codec()
    base = with_overrides(dataclasses.replace(sc, faults=()), simulation={"duration_s": duration_s})
    clean = run(base, cfg, codec)
    out = []
    for name, faults in fault_cases(start_s, end_s).items():
        if on_case is not None:
            on_case(name)
        faulted = run_case(dataclasses.replace(base, faults=faults), cfg, codec)
        out.append(
            compare(name, faulted, (clean.rows, clean.truth, clean.counts), start_s, end_s, duration_s)
        )
    garbage = [garbage_case(base, cfg, codec, clean, share, start_s, end_s) for share in GARBAGE_SHARES]
    return out, garbage


GARBAGE_SHARES = (0.2, 0.5, 1.0)  # of the sensor frames in the window
RECOVERY_WINDOW_S = 30.0  # "back within 2× the clean run" is judged on means over this long


@dataclass(frozen=True)
class GarbageResult:
    """Valid-CRC garbage on a share of the sensor frames in a window, against the clean run."""

    share: float
    garbage_frames: int
    non_finite_rows: int
    invalid_published: int  # out_of_contract frames
    faults_published: int
    valid_used: float  # share of the valid readings in the window the filter used (NaN: none)
    error_during_deg: float  # mean attitude error in the window
    clean_error_during_deg: float
    recovery_s: float  # from the window's end until within 2× the clean run's for good; NaN: never


def garbage_case(
    base: Scenario, cfg: FilterConfig, codec: Codec, clean: Run, share: float, start_s: float, end_s: float
) -> GarbageResult:
    """``share`` of the sensor frames in [start_s, end_s) garbage (the emulator stamps its
    frames with mission time, so a reading's stamp places it in the window)."""
    fault = Fault(kind="garbage", sensor="both", probability=share, start_s=start_s, end_s=end_s)
    r = run(dataclasses.replace(base, faults=(fault,)), cfg, codec)
    t, err = errors_deg(r.rows, r.truth)
    tc, errc = errors_deg(clean.rows, clean.truth)
    during = (t >= start_s) & (t < end_s)
    valid_used = [
        used
        for fid, stamp, used in r.readings
        if start_s <= stamp < end_s and (fid, stamp) not in r.garbage_sent
    ]
    return GarbageResult(
        share,
        len(r.garbage_sent),
        int((~np.isfinite(r.rows[:, csv_columns(*cfg.estimate.augmented)])).any(axis=1).sum()),
        r.invalid_published,
        int(r.counts.get("faults_published", 0)),
        float(np.mean(valid_used)) if valid_used else math.nan,
        float(err[during].mean()) if during.any() else math.nan,
        float(errc[(tc >= start_s) & (tc < end_s)].mean()),
        recovery_within(t, err, np.interp(t, tc, errc), end_s, 2.0),
    )


def recovery_within(t: np.ndarray, err: np.ndarray, clean: np.ndarray, end_s: float, factor: float) -> float:
    """Seconds from ``end_s`` until the error stays within ``factor`` × the clean run's for
    good, both as means over RECOVERY_WINDOW_S about each second (one 10 s bin where the clean
    run happens to be at 0.05° is no fault); 0: never out after the end; NaN: never back."""
    after = t >= end_s
    seconds = ((t[after] - end_s) // 1.0).astype(int)
    if not len(seconds):
        return math.nan
    n = int(seconds.max()) + 1
    box = np.ones(int(RECOVERY_WINDOW_S))

    def rolling(values: np.ndarray) -> np.ndarray:
        return np.convolve(np.bincount(seconds, values, n), box, "same") / np.maximum(
            np.convolve(np.bincount(seconds, None, n), box, "same"), 1
        )

    out = np.nonzero(rolling(err[after]) > factor * rolling(clean[after]))[0]
    if not len(out):
        return 0.0
    if out[-1] == n - 1:
        return math.nan
    return float(out[-1] + 1)


@dataclass(frozen=True)
class FuzzResult:
    random_frames: int
    sensor_frames: int
    received: int
    accepted: int
    rejected: dict[str, int]
    crashes: int
    non_finite_rows: int
    state_finite: bool
    counts: dict[str, int]
    seconds: float


def fuzz(sc: Scenario, cfg: FilterConfig, n_random: int = 1_000_000, seed: int = 1) -> FuzzResult:
    """``n_random`` random frames (half on random identifiers, half on the ICD's with random
    lengths and payloads) mixed at random times into the scenario's own frames, through
    the block decoder and the filter."""
    codec = icd_codec()
    rng = np.random.default_rng(seed)
    frames = [m for _, fs in Emulator(sc, codec).frames(sc.simulation.duration_s) for m in fs]
    good = frames_to_block(frames)
    ours = np.array(sorted(codec.layouts))  # the DBC's identifiers
    ids = np.where(rng.random(n_random) < 0.5, rng.integers(0, 0x800, n_random), rng.choice(ours, n_random))
    dlc = rng.integers(0, 9, n_random)
    data = rng.integers(0, 256, (n_random, 8), dtype=np.uint8)
    data[np.arange(8)[None, :] >= dlc[:, None]] = 0
    stamps = rng.uniform(good.timestamp_s[0], good.timestamp_s[-1], n_random)
    ts = np.concatenate((good.timestamp_s, stamps))
    order = np.argsort(ts, kind="stable")
    block = FrameBlock(
        ts[order],
        np.concatenate((good.ids, ids))[order],
        np.concatenate((good.dlc, dlc))[order],
        np.zeros(len(ts), dtype=np.int64),
        np.concatenate((good.data, data))[order],
    )
    rows = RowCollector()
    est = Estimator(cfg, warm_start=warm_start_from_truth(sc, seed=3), sinks=[rows])
    rx = Receiver(codec)
    crashes = 0
    start = time.perf_counter()
    for i in range(0, len(block), BLOCK_FRAMES):
        part = FrameBlock(
            block.timestamp_s[i : i + BLOCK_FRAMES],
            block.ids[i : i + BLOCK_FRAMES],
            block.dlc[i : i + BLOCK_FRAMES],
            block.flags[i : i + BLOCK_FRAMES],
            block.data[i : i + BLOCK_FRAMES],
        )
        try:
            _feed(est, rx, part)
        except Exception:  # counting crashes is the point
            crashes += 1
    seconds = time.perf_counter() - start
    r = rows.array()
    bank_finite = all(np.all(np.isfinite(h.x)) and np.all(np.isfinite(h.p)) for h in est.bank)
    s = rx.stats
    return FuzzResult(
        n_random,
        len(good),
        s.received,
        s.accepted,
        dict(s.rejected),
        crashes,
        int(
            (~np.isfinite(r[:, csv_columns(*cfg.estimate.augmented)])).any(axis=1).sum()
        ),  # the filter's own columns
        bank_finite,
        dict(est.counts),
        seconds,
    )
