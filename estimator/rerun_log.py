"""rerun recordings of a run, on a ``mission_time`` timeline, logged in column batches.

One recording per run: the body axes in the orbital frame (estimate, and truth when
known), the measured field, measured and estimated rates, 1-σ bounds, innovations
and NIS, bus statistics, and estimate-minus-truth errors when the truth is known.
A blueprint lays the views out. Every sink stays on loopback or in a file.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from types import TracebackType

import numpy as np

from estimator.rerun_viewer import Stopped, check_viewer
from estimator.rows import AUGMENTED_STATES, NU, OMEGA, ROW, Sensor
from hil.errors import HilError
from hil.io.folders import StagedName

TIMELINE = "mission_time"
AXES = "xyz"
RGB = [[230, 60, 60], [60, 180, 60], [60, 110, 230]]
# rerun's file sink, once a write fails (a full disk, a size limit), never finishes a flush; a
# whole orbit's recording is on disk in well under a second, so one this long has failed.
FLUSH_TIMEOUT_S = 10.0
ABANDON_TIMEOUT_S = 1.0  # the run failed already: only what can be had at once


def _rr():
    # In-function, for start-up time: rerun's SDK takes ~0.5 s to import, and a run without
    # rerun (--rerun none, the tuner, the tests) never needs it. Its own log lines (a write
    # that failed, said again by RerunLog.close in one line with the file) only if asked for.
    os.environ.setdefault("RUST_LOG", "off")
    import rerun as rr
    import rerun.blueprint as rrb

    return rr, rrb


def blueprint():
    _, rrb = _rr()
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin="/orbit", name="Body axes in the orbital frame"),
                rrb.TimeSeriesView(origin="/bus", name="Bus frames"),
                row_shares=[3, 1],
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/rates", name="Rates, rad/s"),
                rrb.TimeSeriesView(origin="/field", name="Measured field, µT"),
                rrb.TimeSeriesView(origin="/errors", name="Estimate − truth and 1-σ"),
                rrb.Horizontal(
                    rrb.TimeSeriesView(
                        origin="/residuals/gyro_bias", name="Gyro bias ± 1-σ (and truth), deg/s"
                    ),
                    rrb.TimeSeriesView(
                        origin="/residuals/mag_offset", name="Hard iron ± 1-σ (and truth), µT"
                    ),
                ),
                rrb.Grid(
                    rrb.TimeSeriesView(origin="/innovations", name="Innovations"),
                    rrb.TimeSeriesView(origin="/nis", name="NIS"),
                    rrb.TimeSeriesView(origin="/status", name="MODE and start-up filters"),
                    grid_columns=3,
                ),
            ),
            column_shares=[2, 3],
        ),
        rrb.TimePanel(timeline=TIMELINE),
        collapse_panels=True,
    )


def spawn_loopback_viewer(port: int = 9876, timeout_s: float = 20.0) -> str:
    """Start a rerun viewer that listens on 127.0.0.1 only, and return its gRPC URL.

    ``rr.spawn()`` starts the viewer with rerun's default bind address, 0.0.0.0; this keeps
    it on the loopback. Usage analytics are switched off first, as the viewer sends them.
    """
    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    subprocess.run([exe, "analytics", "disable"], capture_output=True, check=False)
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    with socket.socket() as probe:
        if probe.connect_ex(("127.0.0.1", port)) == 0:
            return url  # a viewer is already listening there
    subprocess.Popen(
        [exe, "--bind", "127.0.0.1", "--port", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as probe:
            if probe.connect_ex(("127.0.0.1", port)) == 0:
                return url
        time.sleep(0.2)
    raise HilError(f"--rerun spawn: no viewer listening on 127.0.0.1:{port} after {timeout_s:.0f} s")


def rerun_file(target: str | None, default_file: Path) -> Path | None:
    """The file a ``--rerun`` value writes (``file``: ``default_file``; ``save:PATH``), if any."""
    if target == "file":
        return default_file
    kind, _, arg = (target or "").partition(":")
    return Path(arg) if kind == "save" and arg else None


def open_rerun(
    target: str | None, default_file: Path, should_stop: Callable[[], bool] = lambda: False
) -> RerunLog | None:
    """The run's recording for a ``--rerun`` value: ``file`` (``default_file``), ``none`` or
    ``None`` (no recording), or a target :class:`RerunLog` takes. ``connect:URL``: the viewer
    is asked first (estimator.rerun_viewer); a stop (``should_stop()``) while it is asked
    means no recording, for a run that is ending anyway."""
    if target in (None, "", "none"):
        return None
    kind, _, url = target.partition(":")
    if kind == "connect":
        try:
            check_viewer(url or None, should_stop)
        except Stopped:
            return None
    return RerunLog(f"save:{default_file}" if target == "file" else target)


class RerunLog:
    """Buffers a run's series and sends them to rerun in column batches.

    ``target`` is ``save:PATH`` (the default, a file), ``spawn`` (a local viewer, listening
    on the loopback only) or ``connect:URL`` (a viewer's gRPC proxy; rerun's default is
    rerun+http://127.0.0.1:9876/proxy). A context manager: closed (:meth:`close`) on exit.
    """

    def __init__(self, target: str, application: str = "cubesat_hil", batch_rows: int = 5000) -> None:
        rr, _ = _rr()
        self.rr = rr
        self.target = target
        self.rec = rr.RecordingStream(application)
        kind, _, arg = target.partition(":")
        self._staged: StagedName | None = None  # a saved file, written under a temporary name
        try:
            if kind == "save" and arg:
                if not Path(arg).parent.is_dir():
                    raise HilError(f"--rerun {target}: no folder {Path(arg).parent} to write it in")
                self._staged = StagedName(arg)  # rerun writes it by name: a file of ours
                # The blueprint sent after, not given to save(): save writes it at once and,
                # past a size limit, blocks for ever; sent, it fails at a flush with a timeout.
                self.rec.save(str(self._staged.temp))
                self.rec.send_blueprint(blueprint())
            elif kind == "spawn":
                self.rec.connect_grpc(spawn_loopback_viewer(), default_blueprint=blueprint())
            elif kind == "connect":
                self.rec.connect_grpc(arg or None, default_blueprint=blueprint())
            else:
                raise HilError(f"--rerun {target!r}: expected save:PATH, spawn or connect:URL")
        except BaseException as exc:
            if self._staged is not None:
                self._staged.discard()
            if isinstance(exc, HilError) or not isinstance(exc, Exception):
                raise
            raise HilError(f"--rerun {target}: {exc}") from None  # rerun raises a variety of errors
        self._rows: list[np.ndarray] = []
        self._n_rows = 0
        self._gyro: list[np.ndarray] = []
        self._mag: list[np.ndarray] = []
        self._bus: list[tuple[float, float, float, float]] = []
        self._batch = batch_rows
        self._last_flush = time.monotonic()
        self._closed = False
        self._log_static()

    def _log_static(self) -> None:
        rr, rec = self.rr, self.rec
        axes = rr.Arrows3D(vectors=np.eye(3), colors=RGB, labels=["x_B", "y_B", "z_B"])
        rec.log(
            "/orbit/frame",
            rr.Arrows3D(
                vectors=np.eye(3) * 1.5, colors=[[120, 120, 120]] * 3, labels=["x_ORB", "y_ORB", "z_ORB"]
            ),
            static=True,
        )
        rec.log("/orbit/estimate/axes", axes, static=True)
        rec.log(
            "/orbit/estimate/field", rr.Arrows3D.from_fields(colors=[255, 200, 0], radii=0.01), static=True
        )
        for group in ("measured", "estimated"):
            for i, a in enumerate(AXES):
                rec.log(
                    f"/rates/{group}/{a}", rr.SeriesLines(names=f"{group} ω_{a}", colors=RGB[i]), static=True
                )
        for i, a in enumerate(AXES):
            rec.log(f"/field/{a}", rr.SeriesLines(names=f"m_{a}", colors=RGB[i]), static=True)
        for name in ("accepted", "rejected", "lost"):
            rec.log(f"/bus/{name}", rr.SeriesLines(names=name), static=True)

    # ------------------------------------------------------------------ sinks

    def rows(self, rows: np.ndarray) -> None:
        """A block of estimate rows; batches go out every ``batch_rows`` rows or every second,
        whichever comes first, so a live viewer follows within a second."""
        self._rows.append(rows)
        self._n_rows += len(rows)
        if self._n_rows >= self._batch or time.monotonic() - self._last_flush >= 1.0:
            self.flush()

    def gyro(self, t_s: np.ndarray, omega_b_rad_s: np.ndarray) -> None:
        """n calibrated gyro readings (n, 3) at mission times ``t_s`` (n,)."""
        self._gyro.append(np.column_stack((t_s, omega_b_rad_s)))

    def mag(self, t_s: np.ndarray, field_ut: np.ndarray, field_b_ut: np.ndarray) -> None:
        """n magnetometer readings, raw and calibrated into body axes, (n, 3) each."""
        self._mag.append(np.column_stack((t_s, field_ut, field_b_ut)))

    def bus(self, t_s: float, accepted: int, rejected: int, lost: int) -> None:
        self._bus.append((t_s, accepted, rejected, lost))

    # ------------------------------------------------------------------ batches

    def _send(self, path: str, t: np.ndarray, values: np.ndarray) -> None:
        rr = self.rr
        self.rec.send_columns(
            path, indexes=[rr.TimeColumn(TIMELINE, duration=t)], columns=rr.Scalars.columns(scalars=values)
        )

    def flush(self) -> None:
        rr = self.rr
        self._last_flush = time.monotonic()
        if self._rows:
            a = np.concatenate(self._rows)
            self._rows.clear()
            self._n_rows = 0
            t = a[:, ROW.t_s]
            q = a[:, [ROW.q1, ROW.q2, ROW.q3, ROW.q0]]  # rerun: x, y, z, w
            self.rec.send_columns(
                "/orbit/estimate",
                indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                columns=rr.Transform3D.columns(quaternion=q),
            )
            for i, a_ in enumerate(AXES):
                self._send(f"/rates/estimated/{a_}", t, a[:, OMEGA][:, i])
            self._send("/errors/sigma_att_deg", t, a[:, ROW.sigma_att_deg])
            self._send("/errors/sigma_rate_deg_s", t, np.degrees(a[:, ROW.sigma_rate_rad_s]))
            for kind, name in ((Sensor.GYRO, "gyro"), (Sensor.MAG, "mag")):
                sel = a[:, ROW.kind] == kind
                if sel.any():
                    for i, a_ in enumerate(AXES):
                        self._send(f"/innovations/{name}/{a_}", t[sel], a[sel, NU][:, i])
                    self._send(f"/nis/{name}", t[sel], a[sel, ROW.nis])
            self._send("/status/mode", t, a[:, ROW.mode])
            self._send("/status/hypotheses", t, a[:, ROW.hypotheses])
            self._residual_rows(t, a)
        if self._gyro:
            g = np.concatenate(self._gyro)
            self._gyro.clear()
            for i, a_ in enumerate(AXES):
                self._send(f"/rates/measured/{a_}", g[:, 0], g[:, 1 + i])
        if self._mag:
            m = np.concatenate(self._mag)
            self._mag.clear()
            for i, a_ in enumerate(AXES):
                self._send(f"/field/{a_}", m[:, 0], m[:, 1 + i])
            unit = m[:, 4:7] / np.linalg.norm(m[:, 4:7], axis=1, keepdims=True)
            self.rec.send_columns(
                "/orbit/estimate/field",
                indexes=[rr.TimeColumn(TIMELINE, duration=m[:, 0])],
                columns=rr.Arrows3D.columns(vectors=unit * 0.8),
            )
        if self._bus:
            b = np.array(self._bus, dtype=float)
            self._bus.clear()
            for i, name in enumerate(("accepted", "rejected", "lost")):
                self._send(f"/bus/{name}", b[:, 0], b[:, 1 + i])

    def _residual_rows(self, t: np.ndarray, a: np.ndarray) -> None:
        """The augmented states the filter estimates, each axis with its ±1-σ band."""
        for name, cols in AUGMENTED_STATES.items():
            if np.isnan(a[:, cols.value]).all():
                continue
            for i, a_ in enumerate(AXES):
                v, s = a[:, cols.value][:, i] * cols.scale, a[:, cols.sigma][:, i] * cols.scale
                self._send(f"/residuals/{name}/{a_}/estimate", t, v)
                self._send(f"/residuals/{name}/{a_}/plus_sigma", t, v + s)
                self._send(f"/residuals/{name}/{a_}/minus_sigma", t, v - s)

    def true_residuals(self, truth: dict[str, np.ndarray]) -> None:
        """The boards' true residuals beside their estimates, where the truth has them."""
        for name, cols in AUGMENTED_STATES.items():
            for a_ in AXES:
                if cols.truth.format(a_) in truth:
                    self._send(
                        f"/residuals/{name}/{a_}/truth",
                        truth["t_s"],
                        truth[cols.truth.format(a_)] * cols.scale,
                    )

    def truth(
        self, t_s: np.ndarray, q_true: np.ndarray, error_deg: np.ndarray, rate_error_deg_s: np.ndarray
    ) -> None:
        """The true body axes and the estimate-minus-truth errors, when the truth is known."""
        rr = self.rr
        self.rec.log(
            "/orbit/truth/axes",
            rr.Arrows3D(
                vectors=np.eye(3) * 0.9, colors=[[200, 200, 200]] * 3, labels=["x_true", "y_true", "z_true"]
            ),
            static=True,
        )
        self.rec.send_columns(
            "/orbit/truth",
            indexes=[rr.TimeColumn(TIMELINE, duration=t_s)],
            columns=rr.Transform3D.columns(quaternion=q_true[:, [1, 2, 3, 0]]),
        )
        self._send("/errors/attitude_deg", t_s, error_deg)
        for i, a in enumerate(AXES):
            self._send(f"/errors/rate_deg_s/{a}", t_s, rate_error_deg_s[:, i])

    def close(self) -> None:
        """Send what is buffered and close the sink (a saved file complete, renamed to its
        name); safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self.flush()
            self.rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
            self.rec.disconnect()
        except Exception as exc:  # rerun's file writer stuck or gone (a full disk), the viewer gone
            if self._staged is None:
                raise HilError(f"--rerun {self.target}: rerun could not send the recording ({exc})") from None
            self._staged.abandon()
            raise HilError(
                f"{self._staged.path}: rerun could not write the recording in {FLUSH_TIMEOUT_S:g} s "
                f"({exc}): a full disk or a file-size limit?"
            ) from None
        if self._staged is not None:
            self._staged.commit()

    def __enter__(self) -> RerunLog:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()
            return
        self._closed = True  # the run failed: what was logged is kept as far as it goes
        try:
            self.flush()
            self.rec.flush(timeout_sec=ABANDON_TIMEOUT_S)
            self.rec.disconnect()
        except Exception:  # a write error as well: the failure being raised says more
            pass
        finally:
            if self._staged is not None:
                self._staged.abandon()
