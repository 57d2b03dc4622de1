"""The estimator as a bus node: a python-can Listener around the codec and the Estimator.

The same node runs under a python-can Notifier in the live service, and is fed
synchronously by the demo and by replay, so every path shares one code path.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import IO

import can
import numpy as np

from estimator.core import Estimator, clock_line
from estimator.published import Estimates
from estimator.rerun_log import RerunLog
from estimator.rows import (
    GYRO_BIAS,
    MAG_OFFSET,
    ROW,
    csv_columns,
    csv_header,
    csv_row_format,
    empty_rows,
    flag_names,
    mode_name,
)
from hil.errors import write_error
from hil.icd.codec import Codec
from hil.icd.receiver import FrameBlock, Receiver, frames_to_block
from hil.icd.records import GyroHk, GyroRate, Kind, MagField, Mode, ObcTime
from hil.io.folders import open_output

STATS_WINDOW = 200_000


class EstimatorNode(can.Listener):
    """Decodes each frame, feeds the estimator, and sends the estimate frames it returns."""

    def __init__(
        self,
        codec: Codec,
        estimator: Estimator,
        *,
        publish: Callable[[can.Message], None] | None = None,
        rerun: RerunLog | None = None,
        on_clock: Callable[[str], None] | None = None,
        publish_codec: Codec | None = None,
    ) -> None:
        """``publish_codec``: the codec the estimates are published in (default ``codec``'s:
        another for a replay played to a bus of another profile)."""
        self.codec = codec
        self.publish_codec = publish_codec or codec
        self.receiver = Receiver(codec)
        self.estimator = estimator
        estimator.set_saturation(codec.saturation(GyroRate), codec.saturation(MagField))
        if not codec.carries(GyroHk):
            estimator.assume_gyro_temperature()
        if not codec.carries(ObcTime):
            estimator.without_mission_clock()
        self.publish = publish
        self.rerun = rerun
        # The latest STATS_WINDOW estimates only: a service runs for days.
        self.latencies_s: deque[float] = deque(maxlen=STATS_WINDOW)  # frame in → estimate out, in this node
        self.ages_s: deque[float] = deque(
            maxlen=STATS_WINDOW
        )  # frame timestamp → estimate out (with queueing)
        self.age_banked: deque[bool] = deque(maxlen=STATS_WINDOW)  # whether the start-up bank was running
        self.publish_errors = 0
        self.on_clock = on_clock  # told once, in words, which clock maps stamps to mission time
        self._last_bus_log = -1.0

    def warm_up(self) -> None:
        """Compile (or load) the decoder and the estimator before the first frame arrives."""
        Receiver(self.codec).accept_block(frames_to_block([can.Message(arbitration_id=0x7FF, data=bytes(8))]))
        self.estimator.warm_up()

    def on_message_received(self, msg: can.Message) -> None:
        """A live frame: a block of one, through the same decoder and estimator as replay."""
        start = time.perf_counter()
        out = self.on_block(frames_to_block([msg]))
        if not len(out.published_rows):
            return
        self.latencies_s.append(time.perf_counter() - start)
        self.ages_s.append(time.time() - msg.timestamp)
        self.age_banked.append(len(self.estimator.bank) > 1)

    def on_block(self, block: FrameBlock) -> Estimates:
        """A block of frames at once (replay, the demo): the same decoder and estimator,
        one call each for the whole block."""
        temp_before = self.estimator.temp_gyro_degc
        dec = self.receiver.accept_block(block)
        out = self.estimator.process_block(dec.kind, dec.timestamp_s, dec.values)
        if self.on_clock is not None:
            self._say_clock()
        if self.rerun is not None:
            self._log_measurements(dec.kind, dec.values, out.frame_t_s, temp_before)
        if len(out.published_rows):
            self._publish(out)
        return out

    def _say_clock(self) -> None:
        est = self.estimator
        if est.clock.source != "none":
            assert self.on_clock is not None
            self.on_clock(clock_line(est.clock_info(), est.cfg.service.obc_wait_s))
            self.on_clock = None

    def _publish(self, out: Estimates) -> None:
        if self.publish is None:  # replay without a bus encodes nothing
            return
        for frame in out.messages(self.publish_codec):
            try:
                self.publish(frame)
            except can.CanError:
                self.publish_errors += 1

    def _log_measurements(
        self, kinds: np.ndarray, values: np.ndarray, frame_t_s: np.ndarray, temp_before: float | None
    ) -> None:
        """The measurements the filter used, calibrated into body axes, to rerun; the gyro's
        with the temperature of the latest GYRO_HK before each frame."""
        est, rr = self.estimator, self.rerun
        assert rr is not None
        m = est.model
        temps = np.where(kinds == Kind.GYRO_HK, values[:, 0], np.nan)
        if temp_before is not None and len(temps):
            temps[0] = temps[0] if kinds[0] == Kind.GYRO_HK else temp_before
        filled = _forward_fill(temps)
        used = ~np.isnan(frame_t_s)
        gyro = used & (kinds == Kind.GYRO_RATE)
        if gyro.any():
            rr.gyro(frame_t_s[gyro], m.calibrated_gyro_rad_s(values[gyro, :3], filled[gyro]))
        mag = used & (kinds == Kind.MAG_FIELD)
        if mag.any():
            rr.mag(frame_t_s[mag], values[mag, :3], m.calibrated_mag_ut(values[mag, :3]))
        if used.any():
            t = float(frame_t_s[used][-1])
            if t - self._last_bus_log >= 1.0:
                s = self.receiver.stats
                rr.bus(t, s.accepted, sum(s.rejected.values()), sum(s.lost.values()))
                self._last_bus_log = t

    def stats(self) -> dict[str, object]:
        lat = np.array(self.latencies_s) * 1e3
        out: dict[str, object] = {
            **self.receiver.stats.as_dict(),
            "clock": self.estimator.clock_info(),
            "estimator": dict(self.estimator.counts),
            "estimates_published": self.estimator.published,
            "publish_errors": self.publish_errors,
        }
        if len(lat):
            out["processing_ms"] = {
                "p50": float(np.percentile(lat, 50)),
                "p99": float(np.percentile(lat, 99)),
            }
        return out


def _forward_fill(a: np.ndarray) -> np.ndarray:
    """Each NaN replaced by the last value before it (NaN before the first)."""
    idx = np.where(np.isnan(a), 0, np.arange(len(a)))
    np.maximum.accumulate(idx, out=idx)
    return a[idx]


class CsvSink:
    """Writes blocks of estimate rows (estimator.rows) to CSV, flushed at least once a second.

    A context manager: the file is closed on exit.
    """

    def __init__(self, path: str | Path, augmented: tuple[str, ...] = (), *, in_place: bool = False) -> None:
        """``augmented``: the augmented states the filter estimates (their columns are written);
        ``in_place``: a live service's, written at its name from the start (hil.io.folders),
        so that a SIGKILL loses at most a second of it."""
        self.path = Path(path)
        self._columns = csv_columns(*augmented)
        self._file: IO[str] = open_output(self.path, "w", in_place=in_place, newline="", encoding="utf-8")
        self._file.write(csv_header(self._columns))
        self._row_format = csv_row_format(self._columns)[:-1]  # the text columns end the line
        self._names: dict[tuple[float, float], str] = {}  # (mode, flags) -> their text columns
        self._last_flush = time.monotonic()

    def __call__(self, rows: np.ndarray) -> None:
        fmt = self._row_format
        names = [
            self._names.get(key)
            or self._names.setdefault(key, f",{mode_name(key[0])},{flag_names(key[1])}\n")
            for key in zip(rows[:, ROW.mode].tolist(), rows[:, ROW.flags].tolist(), strict=True)
        ]
        text = "".join(
            [fmt % tuple(row) + n for row, n in zip(rows[:, self._columns].tolist(), names, strict=True)]
        )
        try:
            self._file.write(text)
            now = time.monotonic()
            if now - self._last_flush >= 1.0:
                self._file.flush()
                self._last_flush = now
        except OSError as exc:
            raise write_error(self.path, exc) from None

    def close(self) -> None:
        """Flush and close the file; safe to call twice."""
        if not self._file.closed:
            try:
                self._file.close()
            except OSError as exc:
                raise write_error(self.path, exc) from None

    def __enter__(self) -> CsvSink:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        abandon = getattr(self._file, "abandon", None)
        if exc_type is not None and abandon is not None:
            abandon()  # the run failed: a file that was there stays as it was
        else:
            self.close()


class LastRow:
    """Keeps the latest estimate row only (a live status line's), for a service that runs for days."""

    def __init__(self) -> None:
        self.row: np.ndarray | None = None

    def __call__(self, rows: np.ndarray) -> None:
        self.row = rows[-1].copy()


def status_text(stats: dict[str, object], row: np.ndarray | None) -> str:
    """A live run's state in one line: the frames' counts and the latest estimate's mode,
    1-σ and, when estimated, the gyro bias and hard iron."""
    rejected = sum(stats["rejected"].values())  # type: ignore[attr-defined]
    lost = sum(stats["lost"].values())  # type: ignore[attr-defined]
    text = f"received {stats['received']}, rejected {rejected}, lost {lost}"
    if row is None:
        return text + "; no estimate yet"
    text += f"; t {row[ROW.t_s]:.1f} s, {Mode(int(row[ROW.mode])).name}, σ {row[ROW.sigma_att_deg]:.3f}°"
    if np.isfinite(row[GYRO_BIAS]).all():
        b = np.degrees(row[GYRO_BIAS])
        text += f", gyro bias [{b[0]:+.4f} {b[1]:+.4f} {b[2]:+.4f}] deg/s"
    if np.isfinite(row[MAG_OFFSET]).all():
        m = row[MAG_OFFSET]
        text += f", hard iron [{m[0]:+.2f} {m[1]:+.2f} {m[2]:+.2f}] µT"
    return text


class RowCollector:
    """Keeps estimate rows in memory, for metrics at the end of a run."""

    def __init__(self) -> None:
        self.blocks: list[np.ndarray] = []

    def __call__(self, rows: np.ndarray) -> None:
        self.blocks.append(rows)

    def array(self) -> np.ndarray:
        return np.concatenate(self.blocks) if self.blocks else empty_rows()
