"""The estimator as a bus node: a python-can Listener around the codec and the Estimator.

The same node runs under a python-can Notifier in the live service, and is fed
synchronously by the demo and by replay, so every path shares one code path.
"""

from __future__ import annotations

import csv
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import IO

import can
import numpy as np

from estimator.core import ROW_FIELDS, Estimator
from estimator.rerun_log import RerunLog
from hil.codec import Codec, GyroRate, MagField, Receiver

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
    ) -> None:
        self.codec = codec
        self.receiver = Receiver(codec)
        self.estimator = estimator
        self.publish = publish
        self.rerun = rerun
        # The latest STATS_WINDOW estimates only: a service runs for days.
        self.latencies_s: deque[float] = deque(maxlen=STATS_WINDOW)  # frame in → estimate out, in this node
        self.ages_s: deque[float] = deque(
            maxlen=STATS_WINDOW
        )  # frame timestamp → estimate out (with queueing)
        self.age_banked: deque[bool] = deque(maxlen=STATS_WINDOW)  # whether the start-up bank was running
        self.publish_errors = 0
        self._last_bus_log = -1.0

    def on_message_received(self, msg: can.Message) -> None:
        start = time.perf_counter()
        rec = self.receiver.accept(msg)
        if rec is None:
            return
        if self.rerun is not None:
            self._log_measurement(rec)
        out = self.estimator.process(rec)
        if not out:
            return
        if self.publish is not None:  # replay without a bus encodes nothing
            for record in out:
                frame, _ = self.codec.to_message(record)
                frame.timestamp = msg.timestamp
                try:
                    self.publish(frame)
                except can.CanError:
                    self.publish_errors += 1
        self.latencies_s.append(time.perf_counter() - start)
        self.ages_s.append(time.time() - msg.timestamp)
        self.age_banked.append(len(self.estimator.bank) > 1)

    def _log_measurement(self, rec: object) -> None:
        est, rr = self.estimator, self.rerun
        assert rr is not None
        if not est.clock.ready or not isinstance(rec, GyroRate | MagField):
            return
        t = est.clock.mission_time(rec.timestamp_s)
        if isinstance(rec, GyroRate):
            temp = est.temp_gyro_degc if est.temp_gyro_degc is not None else est.model.gyro_ref_temp_degc
            rr.gyro(t, est.model.calibrated_gyro_rad_s(np.array(rec.rate_rad_s), temp))
        else:
            field = np.array(rec.field_ut)
            rr.mag(t, field, est.model.calibrated_mag_ut(field))
        if t - self._last_bus_log >= 1.0:
            s = self.receiver.stats
            rr.bus(t, s.accepted, sum(s.rejected.values()), sum(s.lost.values()))
            self._last_bus_log = t

    def stats(self) -> dict[str, object]:
        lat = np.array(self.latencies_s) * 1e3
        out: dict[str, object] = {
            **self.receiver.stats.as_dict(),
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


class CsvSink:
    """Writes blocks of estimate rows (:data:`ROW_FIELDS`) to CSV, flushed at least once a second."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._file: IO[str] = open(self.path, "w", newline="", encoding="utf-8")  # noqa: SIM115
        self._writer = csv.writer(self._file)
        self._writer.writerow(ROW_FIELDS)
        self._last_flush = time.monotonic()

    def __call__(self, rows: np.ndarray) -> None:
        self._writer.writerows([f"{v:.10g}" for v in row] for row in rows.tolist())
        now = time.monotonic()
        if now - self._last_flush >= 1.0:
            self._file.flush()
            self._last_flush = now

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()


class RowCollector:
    """Keeps estimate rows in memory, for metrics at the end of a run."""

    def __init__(self) -> None:
        self.blocks: list[np.ndarray] = []

    def __call__(self, rows: np.ndarray) -> None:
        self.blocks.append(rows)

    def array(self) -> np.ndarray:
        return np.concatenate(self.blocks) if self.blocks else np.empty((0, len(ROW_FIELDS)))


def read_estimates(path: str | Path) -> dict[str, np.ndarray]:
    """An estimates CSV as arrays keyed by :data:`ROW_FIELDS`."""
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {name: data[:, i] for i, name in enumerate(ROW_FIELDS)}
