"""The benchmark suite of the performance issue: every figure measured beside its baseline
in the same run, medians of several repetitions with their spread.

Rows: filter steps/s against filterpy's ExtendedKalmanFilter driven with our f, h, F, H;
offline replay against python-can's LogReader only reading; the live service at a
saturated 1 Mbit/s rate against a listener that only counts; replay cost against capture
length; start-up against ``import can``.
"""

from __future__ import annotations

import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import cantools
import numba
import numpy as np

from estimator.core import Estimator
from estimator.node import EstimatorNode
from hil.app.bench_filter import bench_filter
from hil.app.bench_timing import spread, timed
from hil.app.bench_tune import bench_cluster, bench_flight_tuning, bench_study_tuning
from hil.app.replay import replay_into
from hil.config.filter import load_filter
from hil.config.scenario import load_scenario, with_overrides
from hil.errors import HilError
from hil.icd.codec import Codec
from hil.icd.profile import icd_codec, load_profile
from hil.icd.records import GyroRate, MagField, ObcTime
from hil.io import jsonout
from hil.io.bus import Recorder, open_bus, resolve_bus_config
from hil.io.capture import read_capture
from hil.io.folders import write_output
from hil.resources import EXAMPLE_VENDOR_PROFILE, SEED_SCENARIO
from sim_bus.emulator import Emulator, run_on_bus


def record_scenario(sc, path: Path, codec: Codec | None = None) -> None:
    """Emulate ``sc`` flat out on a virtual bus and record it to ``path`` (in ``codec``'s
    profile, default the ICD's)."""
    config = resolve_bus_config("virtual", f"bench-{time.monotonic_ns()}")
    with open_bus(config, preserve_timestamps=True) as bus, Recorder(config, path) as recorder:
        run_on_bus(Emulator(sc, codec or icd_codec()), bus, sc.simulation.duration_s, recorder=recorder)


def make_capture(folder: Path, orbits: float = 1.0) -> tuple[Path, Path]:
    """A one-orbit capture of the seed scenario as .log and .blf, and as the example vendor
    profile's .log (made once, then reused)."""
    folder.mkdir(parents=True, exist_ok=True)
    log, blf = folder / "orbit.log", folder / "orbit.blf"
    sc = load_scenario(SEED_SCENARIO)
    sc = with_overrides(sc, simulation={"duration_s": sc.orbit.period_s * orbits})
    if not log.exists():
        record_scenario(sc, log)
    if not vendor_capture(folder).exists():
        record_scenario(sc, vendor_capture(folder), load_profile(EXAMPLE_VENDOR_PROFILE).codec)
    if not blf.exists():
        with can.LogReader(str(log)) as reader, can.Logger(str(blf)) as writer:
            for msg in reader:
                msg.channel = None
                writer.on_message_received(msg)
    return log, blf


def vendor_capture(folder: Path) -> Path:
    return folder / "orbit-vendor.log"


def replay_frames(path: Path, profile: Path | None = None) -> int:
    """Read, decode and filter a capture as ``hil replay`` does (blocks, no output files), in
    the bus profile ``profile`` (default the ICD's)."""
    codec = icd_codec() if profile is None else load_profile(profile).codec
    return replay_into(EstimatorNode(codec, Estimator(load_filter())), path)


def read_frames(path: Path) -> int:
    n = 0
    with can.LogReader(str(path)) as reader:
        for _ in reader:
            n += 1
    return n


def bench_replay(log: Path, blf: Path, repeat: int = 3) -> dict[str, Any]:
    out: dict[str, Any] = {"target": "≥ 100,000 frames/s and ≥ 40 % of the bare reading rate"}
    for name, path in (("log", log), ("blf", blf)):
        read = timed(lambda p=path: read_frames(p), repeat)
        replay = timed(lambda p=path: replay_frames(p), repeat)
        out[name] = {
            "read_only_frames_s": read,
            "replay_frames_s": replay,
            "ratio": replay["median"] / read["median"],
        }
    # The same orbit in a vendor's dialect (29-bit, big-endian, deg/s and mG, other axes, 4-bit
    # counters), beside the ICD's .log in the same run: one decoder for both.
    vendor = vendor_capture(log.parent)
    read = timed(lambda: read_frames(vendor), repeat)
    replay = timed(lambda: replay_frames(vendor, EXAMPLE_VENDOR_PROFILE), repeat)
    out["vendor_log"] = {
        "profile": EXAMPLE_VENDOR_PROFILE.name,
        "read_only_frames_s": read,
        "replay_frames_s": replay,
        "ratio": replay["median"] / read["median"],
        "ratio_to_icd_log": replay["median"] / out["log"]["replay_frames_s"]["median"],
        "target": "≥ 80 % of the ICD's .log replay frames/s",
    }
    return out


def tile_capture(src: Path, dst: Path, factor: float) -> int:
    """A capture ``factor`` times as long, by repeating ``src`` with its clock running on."""
    frames = list(read_capture(src))
    span = frames[-1].timestamp - frames[0].timestamp + 0.1
    codec = icd_codec()
    n_total = int(len(frames) * factor)
    seq: dict[int, int] = {}
    with can.Logger(str(dst)) as writer:
        for i in range(n_total):
            base = frames[i % len(frames)]
            shift = (i // len(frames)) * span
            msg = can.Message(
                timestamp=base.timestamp + shift,
                arbitration_id=base.arbitration_id,
                is_extended_id=False,
                data=base.data,
            )
            rec = codec.decode(base.arbitration_id, base.data, msg.timestamp)
            s = seq.get(base.arbitration_id, -1) + 1
            seq[base.arbitration_id] = s & 0xFF
            if isinstance(rec, ObcTime):  # the mission clock runs on across the repetitions
                rec = ObcTime(msg.timestamp, s & 0xFF, rec.mission_time_s + shift)
            else:
                rec = type(rec).from_values(msg.timestamp, s & 0xFF, list(rec.values()))
            msg.data = bytearray(codec.encode(rec)[0])
            writer.on_message_received(msg)
    return n_total


def bench_growth(
    log: Path, folder: Path, factors: tuple[float, ...] = (0.25, 1.0, 4.0, 16.0)
) -> dict[str, Any]:
    """Replay time and peak memory by capture length, each in a fresh process that first
    replays a tiny capture (so loading the compiled code is not counted as length)."""
    warm = folder / "tiled-0.02.log"
    if not warm.exists():
        tile_capture(log, warm, 0.02)
    rows = []
    for f in factors:
        path = log if f == 1.0 else folder / f"tiled-{f:g}.log"
        if not path.exists():
            tile_capture(log, path, f)
        # Peak memory from VmHWM, this process image's own: ru_maxrss carries over the peak
        # of the (much larger, compiling) parent it was forked from.
        code = (
            "import sys, time; from hil.app.bench import replay_frames; replay_frames(sys.argv[2]); "
            "t = time.perf_counter(); n = replay_frames(sys.argv[1]); dt = time.perf_counter() - t; "
            "hwm = next(ln for ln in open('/proc/self/status') if ln.startswith('VmHWM')).split()[1]; "
            "print(n, dt, hwm)"
        )
        done = run_child([sys.executable, "-c", code, str(path), str(warm)], f"the replay of {path}")
        n, dt, rss_kb = done.stdout.split()
        rows.append(
            {
                "orbits": f,
                "frames": int(n),
                "seconds": float(dt),
                "us_per_frame": float(dt) / int(n) * 1e6,
                "peak_rss_mb": int(rss_kb) / 1024,
            }
        )
    base = next(r for r in rows if r["orbits"] == 1.0)
    for prev, r in zip([None, *rows[:-1]], rows, strict=True):
        r["time_per_frame_vs_1_orbit"] = r["us_per_frame"] / base["us_per_frame"]
        if prev is not None:  # the cost of the frames this length adds, free of any fixed cost
            r["marginal_us_per_frame"] = (
                (r["seconds"] - prev["seconds"]) / (r["frames"] - prev["frames"]) * 1e6
            )
    return {"rows": rows, "target": "time linear in length (within 10 %), peak memory flat"}


# ----------------------------------------------------------------------------- live


def live_capture(folder: Path) -> Path:
    """Five minutes of the seed scenario with the boards at their top rates (200 and 100 Hz)."""
    path = folder / "fast-boards-300s.log"
    if not path.exists():
        sc = load_scenario(SEED_SCENARIO)
        sc = with_overrides(
            sc, simulation={"duration_s": 300.0}, gyro={"rate_hz": 200.0}, mag={"rate_hz": 100.0}
        )
        record_scenario(sc, path)
    return path


def bench_live(folder: Path, frames_per_s: float = 8000.0) -> dict[str, Any]:
    """The service's node under a python-can Notifier, fed a capture's frames at a saturated
    classic-CAN rate (``frames_per_s`` sensor frames) by a sender thread pacing absolute
    deadlines; the baseline is the same stream into a listener that only counts.

    The bus stamps each frame when it is sent, so the estimator also has to follow a bus
    clock that runs ~27× faster than mission time (its OBC_TIME fit does).
    """
    frames = list(read_capture(live_capture(folder)))
    codec = icd_codec()
    readings = {codec.frame_id(GyroRate), codec.frame_id(MagField)}
    sensor = sum(1 for m in frames if m.arbitration_id in readings)
    span = frames[-1].timestamp - frames[0].timestamp
    speed = frames_per_s / (sensor / span)

    def one(counting_only: bool) -> dict[str, Any]:
        config = resolve_bus_config("virtual", f"live-{time.monotonic_ns()}")
        with open_bus(config) as tx, open_bus(config) as svc_bus:
            est = Estimator(load_filter())
            node = EstimatorNode(icd_codec(), est, publish=svc_bus.send)
            node.warm_up()
            counted = [0]
            listener = _Counter(counted) if counting_only else node
            t0_capture = frames[0].timestamp
            with can.Notifier(svc_bus, [listener]):
                wall0 = time.monotonic()
                for msg in frames:
                    delay = wall0 + (msg.timestamp - t0_capture) / speed - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                    tx.send(
                        can.Message(arbitration_id=msg.arbitration_id, data=msg.data, is_extended_id=False)
                    )
                wall = time.monotonic() - wall0
                time.sleep(0.5)  # what is still queued after that was not kept up with
        result: dict[str, Any] = {"frames_sent": len(frames), "sensor_frames_per_s": sensor / wall}
        if counting_only:
            result["received"] = counted[0]
            return result
        stats = node.stats()
        lat, age = np.array(node.latencies_s) * 1e3, np.array(node.ages_s) * 1e3
        banked = np.array(node.age_banked)
        tracking_age = age[~banked] if (~banked).any() else age
        result.update(
            {
                "received": stats["received"],
                "filter_updates": est.counts["gyro_updates"] + est.counts["mag_updates"],
                "dropped": len(frames) - stats["received"],
                "estimates_published": est.published,
                "latency_ms_p50": float(np.percentile(lat, 50)),
                "latency_ms_p99": float(np.percentile(lat, 99)),
                "age_ms_p50": float(np.percentile(tracking_age, 50)),
                "age_ms_p99": float(np.percentile(tracking_age, 99)),
                "age_ms_p99_during_start_up_bank": float(np.percentile(age[banked], 99))
                if banked.any()
                else None,
                "late_frames": est.counts["late"],
            }
        )
        return result

    previous = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)  # as the service does: hand the GIL over within 0.5 ms
    try:
        return {
            "baseline_counting_listener": one(True),
            "service": one(False),
            "target": "every frame filtered, estimates published, no drop, latency p50 and p99 ≤ 1 ms",
        }
    finally:
        sys.setswitchinterval(previous)


class _Counter(can.Listener):
    def __init__(self, box: list[int]) -> None:
        self.box = box

    def on_message_received(self, msg: can.Message) -> None:
        self.box[0] += 1


# ----------------------------------------------------------------------------- start-up


def run_child(
    cmd: list[str], what: str, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    """``cmd`` in a child process, its output captured; a failure is one line (``what``, the
    status and the child's last line on stderr), never a CalledProcessError's traceback."""
    done = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if done.returncode != 0:
        status = (
            f"killed by {signal.Signals(-done.returncode).name}"
            if done.returncode < 0
            else f"exit status {done.returncode}"
        )
        said = [line for line in done.stderr.splitlines() if line.strip()]
        raise HilError(f"bench: {what} failed ({status}): {said[-1].strip() if said else 'nothing said'}")
    return done


def bench_startup(repeat: int = 5) -> dict[str, Any]:
    def wall(args: list[str], env: dict[str, str] | None = None) -> float:
        t0 = time.perf_counter()
        run_child([sys.executable, *args], " ".join(args), env)
        return time.perf_counter() - t0

    hil = ["-m", "hil"]
    import_can = spread([wall(["-c", "import can"]) for _ in range(repeat)])
    replay_help = spread([wall([*hil, "replay", "--help"]) for _ in range(repeat)])
    # A machine that has never compiled, then the same again; each demo into a folder of its
    # own (a second -o into the first's folder is refused), all removed after.
    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as runs:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        demo = [
            wall([*hil, "demo", "-d", "5", "--no-rerun", "--json", "-o", str(Path(runs) / f"demo-{i}")], env)
            for i in range(2)
        ]
    return {
        "import_can_s": import_can,
        "hil_replay_help_s": replay_help,
        "demo_5s_first_s": demo[0],
        "demo_5s_second_s": demo[1],
        "target": "hil replay --help under 1 s; a second demo pays no compile time",
    }


def bench_demo(folder: Path, repeat: int = 3, duration_s: float | None = None) -> dict[str, Any]:
    """``hil demo`` for one orbit (or ``duration_s``), beside the bare bus: the same frames (the
    boards' and the estimates, from the demo's own capture) sent by one virtual-bus node to
    another that only receives them."""
    folder.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "hil", "demo", "--no-rerun", "--json"]
    cmd += [] if duration_s is None else ["-d", str(duration_s)]
    what = " ".join(["hil", *cmd[3:]])
    # Each run into a new folder beside the bench's captures (the same disk), removed after:
    # a second -o into a run's folder is refused, and the bench may run any number of times.
    with tempfile.TemporaryDirectory(dir=folder, prefix="demo-") as runs:
        run_child([*cmd, "-o", str(Path(runs) / "warm-up")], what)  # compiled and cached before timing
        walls = []
        for i in range(repeat):
            t0 = time.perf_counter()
            run_child([*cmd, "-o", str(Path(runs) / f"run-{i}")], what)
            walls.append(time.perf_counter() - t0)
        frames = list(read_capture(Path(runs) / "warm-up" / "capture.log"))

    def bare_bus() -> int:
        config = resolve_bus_config("virtual", f"demo-floor-{time.monotonic_ns()}")
        with open_bus(config, preserve_timestamps=True) as a, open_bus(config, preserve_timestamps=True) as b:
            for msg in frames:
                a.send(msg)
                b.recv(0.0)
        return len(frames)

    floor = timed(bare_bus, repeat)
    demo = spread(walls)
    return {
        "demo_one_orbit_wall_s": demo,
        "frames_on_the_bus": len(frames),
        "bare_bus_same_frames_s": len(frames) / floor["median"],
        "ratio_demo_to_bare_bus": demo["median"] / (len(frames) / floor["median"]),
        "target": "hil demo for one orbit a few seconds",
    }


def run_all(
    out: Path | None = None,
    quick: bool = False,
    only: tuple[str, ...] | None = None,
    say: Callable[[str], None] = lambda text: None,
) -> tuple[dict[str, Any], Path]:
    """Every benchmark in turn (or those named in ``only``), the results so far written to the
    JSON file ``out`` (default ``runs/bench-<date>-<time>.json``) after each; ``say`` hears
    which one starts. Returns the results and the file."""
    out = out or Path("runs") / time.strftime("bench-%Y%m%d-%H%M%S.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    folder = Path(".cache/bench")
    results: dict[str, Any] = {"machine": machine()}
    log, blf = make_capture(folder) if not only or {"replay", "growth"} & set(only) else (None, None)
    steps = [
        ("filter", lambda: bench_filter(repeat=3 if quick else 5)),
        ("replay", lambda: bench_replay(log, blf, repeat=1 if quick else 3)),
        ("live", lambda: bench_live(folder)),
        ("growth", lambda: bench_growth(log, folder, (0.25, 1.0, 4.0) if quick else (0.25, 1.0, 4.0, 16.0))),
        ("startup", bench_startup),
        ("demo", lambda: bench_demo(folder, repeat=1 if quick else 3)),
        (
            "tune",
            lambda: {
                "study": bench_study_tuning(folder, quick),
                "flight": bench_flight_tuning(folder, quick),
            },
        ),
        ("cluster", lambda: bench_cluster(folder, quick)),
    ]
    unknown = set(only or ()) - {name for name, _ in steps}
    if unknown:
        raise HilError(
            f"--only: no benchmark {', '.join(sorted(unknown))} (expected {', '.join(n for n, _ in steps)})"
        )
    for name, fn in steps:
        if only and name not in only:
            continue
        say(f"{name} …")
        results[name] = fn()
        write_output(out, jsonout.dumps(results) + "\n")
    return results, out


def machine() -> dict[str, Any]:
    return {
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "platform": platform.platform(),
        "processor": platform.processor(),
        "numpy": np.__version__,
        "numba": numba.__version__,
        "python_can": can.__version__,
        "cantools": cantools.__version__,
    }
