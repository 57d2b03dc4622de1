"""The independent simulator's truth, a numpy .npz (tests/data/foreign/README.md), read by
``read_truth`` as a truth CSV is: into the CSV's names, checked, and a broken or hostile file
one line naming the file and the array (before: "line 1: not UTF-8 text", no hint)."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np
import pytest
from helpers import FOREIGN, foreign_filter, run_hil
from numpy.lib import format as npy_format

from hil.app.replay import replay_capture
from hil.errors import HilError
from hil.io.truth_file import MAX_NPZ_ARRAY_BYTES, MAX_NPZ_MEMBERS, read_truth


def arrays_of(name: str) -> dict[str, np.ndarray]:
    with np.load(FOREIGN / f"{name}-truth.npz", allow_pickle=False) as npz:
        return {k: npz[k] for k in npz.files}


def mapped_by_hand(d: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The mapping tests/helpers.py's foreign_truth did before the library read .npz files:
    the reference the library's reading is held to."""
    out = {"t_s": d["t"]}
    out.update({f"q{i}": d["q"][:, i] for i in range(4)})
    out.update({f"omega_{a}_rad_s": d["w"][:, i] for i, a in enumerate("xyz")})
    if "gyro_bias" in d:
        out.update({f"gyro_bias_{a}_rad_s": d["gyro_bias"][:, i] for i, a in enumerate("xyz")})
    if "mag_offset_extra" in d:
        b_m = np.broadcast_to(np.asarray(d["mag_offset_extra"]) * 1e6, (len(d["t"]), 3))
        out.update({f"mag_offset_{a}_ut": b_m[:, i] for i, a in enumerate("xyz")})
    return out


@pytest.mark.parametrize("name", ["bias-1200", "noobc-600", "sky-1200"])
def test_a_foreign_truth_reads_as_the_hand_mapping_gives_it(name):
    got = read_truth(FOREIGN / f"{name}-truth.npz")
    want = mapped_by_hand(arrays_of(name))
    assert sorted(got) == sorted(want)
    for k in want:
        assert np.array_equal(got[k], want[k]), k
    # the hard iron is the README's 2 µT per axis where the capture has it
    if name == "bias-1200":
        assert np.allclose(np.abs(got["mag_offset_x_ut"]), 2.0)


def test_only_t_q_w_are_needed(tmp_path):
    d = arrays_of("noobc-600")
    path = tmp_path / "bare.npz"
    np.savez(path, t=d["t"], q=d["q"], w=d["w"])
    got = read_truth(path)
    assert sorted(got) == sorted(
        ["t_s", "q0", "q1", "q2", "q3", "omega_x_rad_s", "omega_y_rad_s", "omega_z_rad_s"]
    )


def test_a_per_row_hard_iron_is_taken_row_by_row(tmp_path):
    d = arrays_of("bias-1200")
    ramp = np.outer(np.linspace(0.0, 1.0, len(d["t"])), [1e-6, 2e-6, -3e-6])
    path = tmp_path / "ramp.npz"
    np.savez_compressed(path, **{**d, "mag_offset_extra": ramp})
    got = read_truth(path)
    assert np.array_equal(got["mag_offset_z_ut"], ramp[:, 2] * 1e6)


def _replaced(d: dict[str, np.ndarray], name: str, value: np.ndarray) -> dict[str, np.ndarray]:
    return {**d, name: value}


def _poked(a: np.ndarray, at: tuple[int, ...], value: float) -> np.ndarray:
    a = a.copy()
    a[at] = value
    return a


def _zip(path: Path, members: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)
    return path


def _npy(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a)
    return buf.getvalue()


def _claiming(shape: tuple[int, ...]) -> bytes:
    """A .npy header that claims ``shape`` of float64, and 64 bytes of data."""
    buf = io.BytesIO()
    npy_format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False, "shape": shape})
    return buf.getvalue() + bytes(64)


def broken(tmp_path: Path, kind: str) -> tuple[Path, str]:
    """A truth .npz broken one way, and what its error says."""
    d = arrays_of("noobc-600")
    n = len(d["t"])
    path = tmp_path / f"{kind.replace(' ', '-')}.npz"
    changed = {
        "no w": {k: v for k, v in d.items() if k != "w"},
        "q of three columns": _replaced(d, "q", d["q"][:, :3]),
        "w a row short": _replaced(d, "w", d["w"][:-1]),
        "t a table": _replaced(d, "t", d["t"][:, None]),
        "a NaN rate": _replaced(d, "w", _poked(d["w"], (17, 1), np.nan)),
        "an infinite bias": _replaced(d, "gyro_bias", _poked(d["gyro_bias"], (3, 0), np.inf)),
        "a zero quaternion": _replaced(d, "q", _poked(d["q"], (5,), 0.0)),
        "time going back": _replaced(d, "t", _poked(d["t"], (9,), d["t"][7])),
        "hard iron of two axes": _replaced(d, "mag_offset_extra", np.zeros(2)),
        "one row": {k: (v[:1] if v.shape[:1] == (n,) else v) for k, v in d.items()},
    }
    said = {
        "no w": f"{path}: no array 'w'; a truth .npz has t (s, mission time)",
        "q of three columns": f"{path}: array 'q' of shape ({n}, 3); expected ({n}, 4), as 't' has {n} rows",
        "w a row short": f"{path}: array 'w' of shape ({n - 1}, 3); expected ({n}, 3), as 't' has {n} rows",
        "t a table": f"{path}: array 't' of shape ({n}, 1); it holds one mission time a row, shape (N,)",
        "a NaN rate": f"{path}: w[17, 1] = nan (a truth is finite)",
        "an infinite bias": f"{path}: gyro_bias[3, 0] = inf (a truth is finite)",
        "a zero quaternion": f"{path}: q[5] of norm 0, not a unit quaternion",
        "time going back": f"{path}: t[9] = 1.4 s is not after t[8] = 1.6 s; time must increase",
        "hard iron of two axes": f"{path}: array 'mag_offset_extra' of shape (2,); expected ({n}, 3) or (3,)",
        "one row": f"{path}: array 't' has 1 rows; at least 2 are needed",
    }
    if kind in changed:
        np.savez(path, **changed[kind])
        return path, said[kind]
    if kind == "objects":
        np.savez(path, **_replaced(d, "w", np.array([{"rate": 1}] * n, dtype=object)))
        return path, f"{path}: array 'w' is of object; a truth array holds numbers"
    if kind == "an .npy named .npz":
        path.write_bytes(_npy(d["q"]))
        return path, f"{path}: a numpy .npy array, not a numpy .npz truth"
    if kind == "text named .npz":
        path.write_text("t_s,q0\n")
        return path, f"{path}: not a zip archive, not a numpy .npz truth"
    if kind == "cut in half":
        whole = tmp_path / "whole.npz"
        np.savez(whole, **d)
        path.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])
        return path, f"{path}: not a readable numpy .npz ("
    if kind == "an array claiming 320 GB":
        _zip(path, {"t.npy": _npy(d["t"]), "q.npy": _claiming((10**10, 4)), "w.npy": _npy(d["w"])})
        most = f"a truth array is at most {MAX_NPZ_ARRAY_BYTES:,}"
        return path, f"{path}: array 'q' of shape (10000000000, 4) is 320,000,000,000 bytes; {most}"
    if kind == "a member that is not .npy":
        _zip(path, {"t.npy": b"not an array", "q.npy": _npy(d["q"]), "w.npy": _npy(d["w"])})
        return path, f"{path}: array 't' cannot be read ("
    if kind == "a thousand members":
        members = {f"x{i}.npy": b"" for i in range(1000)}
        _zip(path, {**members, "t.npy": _npy(d["t"]), "q.npy": _npy(d["q"]), "w.npy": _npy(d["w"])})
        return path, f"{path}: a zip of 1003 members in a directory of"
    raise AssertionError(kind)


KINDS = [
    "no w",
    "q of three columns",
    "w a row short",
    "t a table",
    "a NaN rate",
    "an infinite bias",
    "a zero quaternion",
    "time going back",
    "hard iron of two axes",
    "one row",
    "objects",
    "an .npy named .npz",
    "text named .npz",
    "cut in half",
    "an array claiming 320 GB",
    "a member that is not .npy",
    "a thousand members",
]


@pytest.mark.parametrize("kind", KINDS)
def test_a_broken_truth_npz_is_one_error_naming_the_file_and_the_array(tmp_path, kind):
    path, said = broken(tmp_path, kind)
    with pytest.raises(HilError) as exc:
        read_truth(path)
    assert str(exc.value).startswith(said), exc.value
    assert "\n" not in str(exc.value)


def test_the_bounds_are_a_truth_s_not_a_hostile_file_s():
    """The bounds leave room for a long truth (days at 10 Hz) and none for a bomb."""
    assert MAX_NPZ_ARRAY_BYTES // (4 * 8) > 3 * 86_400 * 10 and MAX_NPZ_MEMBERS < 1000


@pytest.mark.parametrize("kind", ["w a row short", "a zero quaternion", "an array claiming 320 GB"])
def test_replay_with_a_broken_truth_npz_is_one_line_and_exit_status_2(tmp_path, kind):
    path, said = broken(tmp_path, kind)
    got = run_hil("replay", FOREIGN / "noobc-600.log", "-t", path, "--rerun", "none", "-o", tmp_path / "out")
    assert said in got.one_line_error("replay", path)


def test_a_binary_file_given_as_a_truth_says_what_a_truth_file_is(tmp_path):
    path = tmp_path / "photo.truth.csv"
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)))
    got = run_hil("replay", FOREIGN / "noobc-600.log", "-t", path, "--rerun", "none", "-o", tmp_path / "out")
    line = got.one_line_error("replay", path)
    assert f"{path}, line 1: not UTF-8 text (byte 0x89 at column 1)" in line
    assert "a CSV whose header names t_s" in line and "a numpy .npz of arrays t, q, w" in line


def write_csv_form(truth: dict[str, np.ndarray], path: Path) -> Path:
    """A truth as a truth CSV, every value to its last bit (%.17g)."""
    names = list(truth)
    table = np.column_stack([truth[k] for k in names])
    np.savetxt(path, table, fmt="%.17g", delimiter=",", header=",".join(names), comments="")
    return path


def test_a_replay_scores_a_foreign_capture_against_its_npz_as_against_the_same_truth_in_csv(tmp_path):
    npz = FOREIGN / "noobc-600-truth.npz"
    csv = write_csv_form(read_truth(npz), tmp_path / "noobc-600.truth.csv")
    cfg = foreign_filter("noobc-600")
    capture = FOREIGN / "noobc-600.log"
    by_npz = replay_capture(capture, cfg, truth_csv=npz, out=tmp_path / "npz", rerun_target=None)
    by_csv = replay_capture(capture, cfg, truth_csv=csv, out=tmp_path / "csv", rerun_target=None)
    assert by_npz.accuracy is not None and by_npz.accuracy["samples"] > 1000
    assert repr(by_npz.accuracy) == repr(by_csv.accuracy)  # every figure to its last bit, NaN too
    assert by_npz.accuracy.get("final_errors")  # the residuals are scored too


def test_an_npz_truth_covering_a_third_of_the_capture_is_refused(tmp_path):
    """replay's coverage check (hil.app.replay.truth_coverage) holds for an .npz as for a CSV."""
    d = arrays_of("noobc-600")
    third = len(d["t"]) // 3
    path = tmp_path / "third.npz"
    np.savez(path, **{k: (v[:third] if v.shape[:1] == d["t"].shape else v) for k, v in d.items()})
    with pytest.raises(HilError) as err:
        replay_capture(
            FOREIGN / "noobc-600.log",
            foreign_filter("noobc-600"),
            truth_csv=path,
            out=tmp_path / "out",
            rerun_target=None,
        )
    assert str(err.value).startswith(f"{path}: the truth covers mission time 0–")
