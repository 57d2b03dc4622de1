"""Write errors are errors (issue "Reliability III", items 3 and 4): under a file-size limit
(RLIMIT_FSIZE, what a full disk does to a writer: EFBIG for ENOSPC) every format and every
writer, ours, python-can's threads and rerun's, ends in one line naming the file, exit 2, no
traceback, and a file that was there before is left as it was."""

import math
import sqlite3
import subprocess
import sys

import pytest
from helpers import REPO

from hil.cli import main

LIMITED = """
import resource, sys
resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, {limit}))
from hil.cli import main
sys.exit(main(sys.argv[1:]))
"""


def hil_limited(limit_bytes, *args, cwd):
    """``hil ARGS`` in a process whose files cannot grow past ``limit_bytes``."""
    done = subprocess.run(
        [sys.executable, "-c", LIMITED.format(limit=limit_bytes), *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
        env={**__import__("os").environ, "PYTHONPATH": str(REPO)},
    )
    return done.returncode, done.stdout, done.stderr


def one_line(rc, err):
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err and "Exception" not in err, (rc, err)
    return lines[0]


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    """20,000 rows of gyro and magnetometer samples: 43,000 frames, a few MB in any format."""
    path = tmp_path_factory.mktemp("tables") / "big.csv"
    rows = ["t_s,gyro_x_rad_s,gyro_y_rad_s,gyro_z_rad_s,mag_x_ut,mag_y_ut,mag_z_ut,temp_degc"]
    for i in range(20000):
        t = i * 0.05
        rows.append(
            f"{t:.3f},0.001,0.002,0.003,{20 * math.cos(t / 100):.3f},{20 * math.sin(t / 100):.3f},10,20"
        )
    path.write_text("\n".join(rows) + "\n")
    return path


@pytest.mark.parametrize("suffix", [".log", ".blf", ".asc", ".csv", ".trc", ".db", ".mf4"])
def test_convert_past_a_size_limit_is_one_line_and_the_old_capture_stays(table, tmp_path, suffix):
    out = tmp_path / f"uf{suffix}"
    out.write_bytes(b"an earlier capture")
    rc, stdout, err = hil_limited(100_000, "convert", table, "-o", out, "--force", cwd=tmp_path)
    line = one_line(rc, err)
    assert str(out.name) in line and "frames in" not in stdout, line
    assert out.read_bytes() == b"an earlier capture"
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]  # no temporary file left


def test_an_sqlite_capture_holds_every_frame(table, tmp_path):
    """python-can's SQLite writer drops what is queued past one batch when stopped."""
    out = tmp_path / "all.db"
    assert main(["convert", str(table), "-o", str(out)]) == 0
    with sqlite3.connect(out) as db:
        assert db.execute("SELECT COUNT(*) FROM messages").fetchone()[0] == 43000


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    path = tmp_path_factory.mktemp("cap") / "r.log"
    assert main(["emulate", "-i", "virtual", "-d", "60", "-r", str(path)]) == 0
    return path


@pytest.mark.parametrize("rerun", ["file", "none"])
@pytest.mark.parametrize("limit", [20_000, 120_000])
def test_replay_past_a_size_limit_is_one_line_naming_the_file(capture, tmp_path, rerun, limit):
    rc, _, err = hil_limited(
        limit,
        "replay",
        capture,
        "-o",
        tmp_path / "o",
        "--rerun",
        rerun,
        "-f",
        REPO / "filters/seed.toml",
        cwd=tmp_path,
    )
    line = one_line(rc, err)
    assert f"{tmp_path / 'o'}/" in line or "o/" in line, line
    assert not [p for p in (tmp_path / "o").iterdir() if p.name.startswith(".hil-")]


KERNEL_UNSAVED = """
import resource, sys
import numpy as np
from hil.jit import jit
resource.setrlimit(resource.RLIMIT_FSIZE, (64, 64))  # below any compiled kernel's file

@jit
def total(x):
    s = 0.0
    for v in x:
        s += v
    return s

print(total(np.arange(5.0)))
"""


def test_a_compiled_kernel_that_cannot_be_saved_is_said_and_the_run_goes_on(tmp_path):
    script = tmp_path / "kernel.py"  # numba caches what a file defines, not what -c does
    script.write_text(KERNEL_UNSAVED)
    env = {"PATH": "/usr/bin:/bin", "PYTHONPATH": str(REPO), "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    done = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "10.0"
    said = [line for line in done.stderr.splitlines() if line.strip()]
    assert len(said) == 1 and said[0].startswith("hil: numba cache: a compiled kernel not saved"), said
    assert "File too large" in said[0]
