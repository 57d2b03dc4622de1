"""What several tests do the same way: the emulator's frames through the receiver (and into an
estimator), and the emulator on a virtual bus recorded to a capture. Tests only: production
code never imports this."""

from __future__ import annotations

import dataclasses
import os
import resource
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np
from hypothesis import settings

from estimator.core import Estimator, WarmStart
from estimator.node import RowCollector
from estimator.published import Estimates
from estimator.rows import ROW
from hil.config.calibration import calibration_sections, filter_document, read_calibration
from hil.config.filter import FilterConfig, filter_from_dict
from hil.config.scenario import Scenario
from hil.config.schema import read_toml
from hil.icd.codec import Codec
from hil.icd.profile import icd_codec
from hil.icd.receiver import Receiver
from hil.icd.records import MAX_SIGNALS, Flags, Kind, Record
from hil.io.bus import Recorder, open_bus, resolve_bus_config
from hil.io.truth_file import TruthInMemory, TruthWriter, read_truth, truth_metadata, truth_paths
from hil.physics.quaternion import quat_from_axis_angle, quat_mul
from hil.resources import FLIGHT_FILTER
from sim_bus.emulator import Emulator, RunSummary, run_on_bus

REPO = Path(__file__).resolve().parents[1]


def being_written(path: Path) -> bool:
    """Whether ``path`` is there or being written: an output is made under a temporary name
    beside it, ``.hil-PID-NAME``, and takes its name when complete (hil.io.folders)."""
    return path.exists() or any(path.parent.glob(f".hil-*-{path.name}"))


def examples(n: int) -> settings:
    """A property's settings: ``n`` examples under the default and CI profiles (100 examples
    each), scaled with the profile loaded (tests/conftest.py: ``long`` runs 100 times as many)."""
    return settings(max_examples=max(1, n * settings().max_examples // 100))


def decoded_instants(
    sc: Scenario,
    codec: Codec,
    *,
    duration_s: float | None = None,
    timestamp_base_s: float = 0.0,
    truth_writer: object | None = None,
    restamp: Callable[[list[can.Message]], None] | None = None,
    rx: Receiver | None = None,
) -> Iterator[tuple[float, list[Record]]]:
    """Each instant of the emulator's frames (no bus; stamped ``timestamp_base_s`` + mission
    time, then changed in place by ``restamp`` if given, as a live bus would stamp them),
    decoded by one receiver: (mission time, the records it accepted)."""
    rx = rx or Receiver(codec)
    duration = sc.simulation.duration_s if duration_s is None else duration_s
    for t_s, frames in Emulator(sc, codec, truth_writer=truth_writer).frames(duration, timestamp_base_s):
        if restamp is not None:
            restamp(frames)
        yield t_s, [rec for rec in map(rx.accept, frames) if rec is not None]


def feed_one(est: Estimator, rec: Record) -> Estimates:
    """One decoded record into the estimator, as a block of one (what the live node does
    with a frame): what it produced."""
    values = np.zeros((1, MAX_SIGNALS))
    values[0, : len(rec.values())] = rec.values()
    return est.process_block(np.array([Kind[rec.FRAME]], dtype=np.int64), np.array([rec.timestamp_s]), values)


def feed(est: Estimator, rec: Record) -> list[Record]:
    """:func:`feed_one`, the estimate records it published."""
    return feed_one(est, rec).records()


def run_filter(
    sc: Scenario,
    cfg: FilterConfig,
    warm: WarmStart | None = None,
    *,
    on_step: Callable[[Estimator, TruthInMemory], None] | None = None,
) -> tuple[Estimator, np.ndarray, dict[str, np.ndarray]]:
    """The emulator's frames straight into an estimator (the codec in between): the estimator,
    its rows and the truth. ``on_step(est, truth)`` after each instant once the filter runs."""
    codec = icd_codec()
    tap = TruthInMemory()
    rows = RowCollector()
    est = Estimator(cfg, warm_start=warm, sinks=[rows])
    for _, records in decoded_instants(sc, codec, truth_writer=tap):
        for rec in records:
            feed(est, rec)
        if on_step is not None and est.bank:
            on_step(est, tap)
    return est, rows.array(), tap.truth()


def warm_start_drawn(
    sc: Scenario, rng: np.random.Generator, sigma_att_deg: float = 3.0, sigma_rate_deg_s: float = 0.02
) -> WarmStart:
    """A warm start whose errors from the scenario's initial state are drawn from the 1-σ it
    declares, so that its P0 is true (for NEES over a Monte Carlo)."""
    sigma_att, sigma_w = np.radians(sigma_att_deg), np.radians(sigma_rate_deg_s)
    rotvec = rng.standard_normal(3) * sigma_att
    q0 = quat_mul(np.asarray(sc.initial.q_orb2b), quat_from_axis_angle(rotvec, np.linalg.norm(rotvec)))
    w0 = np.asarray(sc.initial.omega_b_rad_s) + rng.standard_normal(3) * sigma_w
    return WarmStart(0.0, q0, w0, sigma_att_deg, sigma_w)


def emulate_to_capture(
    sc: Scenario, codec: Codec, folder: Path, name: str, **run_kwargs: object
) -> tuple[RunSummary, Path, dict[str, np.ndarray]]:
    """The emulator on a fresh virtual channel, recorded by a separate node to ``name``.log
    with its truth beside it: the run's summary, the capture and the truth."""
    config = resolve_bus_config("virtual", f"test-{name}-{time.monotonic_ns()}")
    capture = folder / f"{name}.log"
    with ExitStack() as stack:
        bus = open_bus(config, preserve_timestamps=True)
        stack.callback(bus.shutdown)
        recorder = stack.enter_context(Recorder(config, capture))
        truth = stack.enter_context(TruthWriter(truth_paths(capture)[0], truth_metadata(sc)))
        summary = run_on_bus(
            Emulator(sc, codec, truth_writer=truth),
            bus,
            sc.simulation.duration_s,
            recorder=recorder,
            **run_kwargs,
        )
    return summary, capture, read_truth(truth_paths(capture)[0])


def start_emulate(capture: Path, **popen: object) -> subprocess.Popen:
    """``hil emulate`` in a process of its own: the virtual bus at real time for up to 600 s,
    recorded to ``capture`` with its truth beside it (``popen``: subprocess.Popen's options)."""
    cmd = [
        sys.executable,
        "-m",
        "hil",
        "emulate",
        "-i",
        "virtual",
        "--speed",
        "1",
        "-d",
        "600",
        "-r",
        str(capture),
    ]
    return subprocess.Popen(cmd, cwd=REPO, **popen)  # type: ignore[call-overload]


@dataclass(frozen=True)
class HilRun:
    """What a ``hil`` process did: its exit status (None: it was still running at its
    deadline, and was killed), stdout and stderr."""

    rc: int | None
    out: str
    err: str

    def one_line_error(self, command: str, names: object) -> str:
        """Assert the run refused its input as promised: exit status 2, no traceback, one
        line on stderr naming ``names``; return that line."""
        assert self.rc == 2 and "Traceback" not in self.err and len(self.err.splitlines()) == 1, self
        assert self.err.startswith(f"hil {command}: error: ") and str(names) in self.err, self.err
        return self.err.strip()


HIL_MEMORY_BYTES = 4 << 30  # a hil process's address space in run_hil: a replay runs in 3 GiB


def run_hil(
    *args: object,
    cwd: Path | None = None,
    timeout_s: float = 120.0,
    stdin: object = None,
    max_file_bytes: int | None = None,
) -> HilRun:
    """``hil ARGS`` in a process of its own, bounded as a hostile input's test must be: its
    address space limited to HIL_MEMORY_BYTES (an unbounded read fails there, not in the
    machine) and killed after ``timeout_s`` (a read that blocks forever fails the test).
    ``max_file_bytes``: a write beyond it fails (EFBIG), as on a full disk: an output is never
    written through a link, so /dev/full cannot stand in for one."""

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (HIL_MEMORY_BYTES, HIL_MEMORY_BYTES))
        if max_file_bytes is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (max_file_bytes, max_file_bytes))
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)

    proc = subprocess.Popen(
        [sys.executable, "-m", "hil", *map(str, args)],
        cwd=cwd or REPO,
        stdin=stdin if stdin is not None else subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=limit,
        start_new_session=True,  # its own process group: a run's workers are killed with it
    )
    try:
        out, err = proc.communicate(timeout=timeout_s)
        return HilRun(proc.returncode, out, err)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        return HilRun(None, out, err)


# ----------------------------------------------------------------------------- foreign captures

# Captures from an independent simulator (../shared/foreign/, copied here with their README so
# that every checkout and CI runs them; a later issue adds the others it needs).
FOREIGN = REPO / "tests" / "data" / "foreign"


def foreign_filter(name: str, base: Path | None = None, field: dict | None = None) -> FilterConfig:
    """The filter for a capture of tests/data/foreign/ as `hil filter new` writes it from
    ``NAME.json`` (its README's "To build a filter for them"), with the states, tuning and
    service of the filter file ``base`` (default filters/flight.toml). The Kepler captures'
    field is that simulator's axial dipole (g10 = −31,200 nT, its README); ``field``: for a TLE
    capture, another field model than the full IGRF (e.g. ``{"model": "tilted", ...}``)."""
    base_path = base or FLIGHT_FILTER
    cal = read_calibration(FOREIGN / f"{name}.json")
    if "tle1" in cal.get("scenario", cal):
        cal["field"] = {"model": "igrf", "degree": 13, **(field or {})}
    else:
        cal["field"] = {"model": "axial", "g10_nt": -31200.0}
    data = read_toml(base_path)
    states = tuple(k for k, on in data.get("estimate", {}).items() if on)
    sections, _ = calibration_sections(cal, f"{name}.json")
    return filter_from_dict(filter_document(sections, data, states), f"{base_path.name} for {name}")


def foreign_filter_file(
    name: str, path: Path, base: Path | None = None, values: dict[str, float] | None = None
) -> Path:
    """:func:`foreign_filter` written as a filter file at ``path`` (for what takes a file), with
    ``values`` (dotted paths, ``gyro.noise_rad_s``) put in."""
    from estimator.tune_output import filter_toml

    cfg = foreign_filter(name, base)
    data = {
        k: dataclasses.asdict(getattr(cfg, k))
        for k in (f.name for f in dataclasses.fields(cfg))
        if k != "source" and getattr(cfg, k) is not None  # no [aero] without drag
    }
    data = {k: {n: v for n, v in table.items() if v not in ("", ())} for k, table in data.items()}
    path.write_text(
        filter_toml(data, path.parent, values or {}, f"{name}'s filter (tests/helpers.py)"), encoding="utf-8"
    )
    return path


def assert_gyro_and_field_agree(rows: np.ndarray, counts: dict[str, int]) -> None:
    """A run whose gyro and field never disagreed (estimator.consistency): no interval counted,
    no estimate with MEAS_IMPLAUSIBLE (nothing else refused a reading as impossible either)."""
    assert counts.get("gyro_field_disagreements", 0) == 0, counts
    assert not (rows[:, ROW.flags].astype(int) & Flags.MEAS_IMPLAUSIBLE).any()


def foreign_truth(name: str) -> dict[str, np.ndarray]:
    """A foreign capture's truth in our truth file's names (hil.io.truth_file reads its .npz):
    the attitude and rate at each ``t_s``, and where present the residuals the calibration
    misses."""
    return read_truth(FOREIGN / f"{name}-truth.npz")
