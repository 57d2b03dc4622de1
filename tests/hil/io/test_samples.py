"""``hil convert``: lab tables whose boards sample at their own instants, one table or one per
board, times in seconds or microseconds, a temperature per board; every mistake one line."""

import math

import can
import numpy as np
import pytest
from helpers import run_hil

from estimator.rows import read_estimates
from hil.cli import main
from hil.errors import HilError
from hil.icd.profile import icd_codec
from hil.icd.receiver import Receiver
from hil.icd.records import GyroHk, GyroRate, MagField, MagHk, ObcTime
from hil.io.capture import read_capture

HEADER = "t_s,gyro_x_rad_s,gyro_y_rad_s,gyro_z_rad_s,mag_x_ut,mag_y_ut,mag_z_ut,temp_gyro_degc,temp_mag_degc"
GYRO_STEP, MAG_STEP, TEMP_STEP = 2.0**-14, 0.005, 0.01  # the ICD's factors


def decoded(capture):
    """(record, timestamp) of every frame, through the receiver, which must accept them all."""
    rx = Receiver(icd_codec())
    out = [(rx.accept(msg), msg.timestamp) for msg in read_capture(capture)]
    assert all(rec is not None for rec, _ in out) and not rx.stats.rejected
    return out


def frames(capture):
    return [(m.arbitration_id, bytes(m.data), round(m.timestamp, 6)) for m in can.LogReader(str(capture))]


def convert(*args):
    return main(["convert", *map(str, args)])


@pytest.fixture(scope="module")
def emulated(tmp_path_factory):
    """Two minutes of the seed scenario (gyro at 0.0, 0.1, … s, magnetometer at 0.05, 0.15, …)
    and the same frames as a lab's table: a row per instant, each board's cells empty where
    it has no sample, each temperature on the row of its HK frame."""
    folder = tmp_path_factory.mktemp("emulated")
    capture = folder / "run.log"
    assert main(["emulate", "-i", "virtual", "-d", "120", "-r", str(capture)]) == 0
    rows: dict[str, dict[str, tuple[float, ...]]] = {}
    t0 = None
    for rec, stamp in decoded(capture):
        t0 = stamp if t0 is None else t0
        row = rows.setdefault(f"{stamp - t0:.6f}", {})
        if isinstance(rec, GyroRate):
            row["gyro"] = rec.rate_rad_s
        elif isinstance(rec, MagField):
            row["mag"] = rec.field_ut
        elif isinstance(rec, GyroHk):
            row["temp_gyro"] = (rec.temp_degc,)
        elif isinstance(rec, MagHk):
            row["temp_mag"] = (rec.temp_degc,)
    lines = [HEADER]
    for t, row in rows.items():
        cells = [t]
        for name, width in (("gyro", 3), ("mag", 3), ("temp_gyro", 1), ("temp_mag", 1)):
            cells += [repr(v) for v in row[name]] if name in row else [""] * width
        lines.append(",".join(cells))
    table = folder / "lab.csv"
    table.write_text("\n".join(lines) + "\n")
    return capture, table, t0


def test_an_emulated_run_as_an_asynchronous_table_converts_back_to_its_own_frames(emulated, tmp_path):
    capture, table, t0 = emulated
    assert ",,," in table.read_text()  # the boards' rows do alternate
    out = tmp_path / "lab.log"
    assert convert(table, "-o", out, "--base-time", repr(t0)) == 0
    assert frames(out) == frames(capture)


def test_the_converted_table_replays_to_the_emulated_run_s_estimates(emulated, tmp_path):
    capture, table, t0 = emulated
    out = tmp_path / "lab.log"
    assert convert(table, "-o", out, "--base-time", repr(t0)) == 0
    for name, path in (("run", capture), ("lab", out)):
        assert main(["replay", str(path), "--rerun", "none", "-o", str(tmp_path / name)]) == 0
    run, lab = (read_estimates(tmp_path / name / "estimates.csv") for name in ("run", "lab"))
    sigma = lab["sigma_att_deg"]
    assert len(lab["t_s"]) > 2000 and sigma[-1] < min(3.0, sigma[0])  # it estimates, and converges
    assert run.keys() == lab.keys()
    for column in run:
        np.testing.assert_array_equal(lab[column], run[column], err_msg=column)


def test_a_gyro_table_in_microseconds_and_a_magnetometer_table_merge_into_the_one_table_s_frames(
    emulated, tmp_path
):
    _, table, _ = emulated
    gyro = ["t_us,gyro_x_rad_s,gyro_y_rad_s,gyro_z_rad_s,temp_gyro_degc"]
    mag = ["mag_z_ut,mag_x_ut,mag_y_ut,t_s"]  # columns in another order
    temp_mag = ["t_s,temp_mag_degc"]  # the magnetometer's temperature in a table of its own
    for line in table.read_text().splitlines()[1:]:
        t, gx, gy, gz, mx, my, mz, tg, tm = line.split(",")
        if gx or tg:
            gyro.append(f"{round(float(t) * 1e6)},{gx},{gy},{gz},{tg}")
        if mx:
            mag.append(f"{mz},{mx},{my},{t}")
        if tm:
            temp_mag.append(f"{t},{tm}")
    files = {"gyro.csv": gyro, "mag.csv": mag, "temp_mag.csv": temp_mag}
    for name, lines in files.items():
        (tmp_path / name).write_text("\n".join(lines) + "\n")
    assert convert(table, "-o", tmp_path / "one.log") == 0
    assert convert(*(tmp_path / n for n in files), "-o", tmp_path / "three.log") == 0
    assert frames(tmp_path / "three.log") == frames(tmp_path / "one.log")


def irregular_table(rng):
    """Boards at their own irregular instants (gyro ~8 Hz, magnetometer ~3 Hz, one instant
    shared), temperatures at their own times too: the rows as text and what each holds."""
    t_gyro = np.cumsum(rng.uniform(0.05, 0.2, 40))
    t_mag = np.sort(np.concatenate((rng.uniform(0.3, t_gyro[-1], 14), [t_gyro[7]])))
    t_tg = np.sort(rng.uniform(0.0, t_gyro[-1], 6))
    t_tm = np.sort(rng.uniform(0.0, t_gyro[-1], 8))
    events = []  # (t, column group, values)
    events += [(t, "gyro", rng.uniform(-1.9, 1.9, 3)) for t in t_gyro]
    events += [(t, "mag", rng.uniform(-160, 160, 3)) for t in t_mag]
    events += [(t, "temp_gyro", rng.uniform(-40, 80, 1)) for t in t_tg]
    events += [(t, "temp_mag", rng.uniform(-40, 80, 1)) for t in t_tm]
    events.sort(key=lambda e: e[0])
    lines = [HEADER]
    for t, group, values in events:  # one row each, the shared instant on two rows
        cells = {g: [""] * w for g, w in (("gyro", 3), ("mag", 3), ("temp_gyro", 1), ("temp_mag", 1))}
        cells[group] = [f"{v:.6f}" for v in values]
        lines.append(
            ",".join([f"{t:.6f}", *cells["gyro"], *cells["mag"], *cells["temp_gyro"], *cells["temp_mag"]])
        )
    by_group = {
        g: [(round(t, 6), np.round(v, 6)) for t, gg, v in events if gg == g]
        for g in ("gyro", "mag", "temp_gyro", "temp_mag")
    }
    return lines, by_group


def expected_hk(board, temps):
    """Independently: at the board's first sample of each whole second, its latest
    temperature at or before it (none before the first)."""
    out, seconds = [], set()
    for t, _ in board:
        if math.floor(t) in seconds:
            continue
        seconds.add(math.floor(t))
        before = [temp for tt, temp in temps if tt <= t]
        if before:
            out.append((t, before[-1][0]))
    return out


def test_irregular_boards_decode_to_the_table_s_values_and_each_board_its_own_temperature(tmp_path):
    lines, want = irregular_table(np.random.default_rng(7))
    table = tmp_path / "lab.csv"
    table.write_text("\n".join(lines) + "\n")
    assert convert(table, "-o", tmp_path / "lab.log", "--base-time", "100") == 0
    got: dict[type, list] = {ObcTime: [], GyroRate: [], MagField: [], GyroHk: [], MagHk: []}
    for rec, stamp in decoded(tmp_path / "lab.log"):
        got[type(rec)].append((round(stamp - 100, 6), rec))
    for rtype, group, step in ((GyroRate, "gyro", GYRO_STEP), (MagField, "mag", MAG_STEP)):
        assert [t for t, _ in got[rtype]] == pytest.approx([t for t, _ in want[group]], abs=1e-6)
        values = np.array([rec.values() for _, rec in got[rtype]])
        np.testing.assert_allclose(values, [v for _, v in want[group]], atol=step / 2 + 1e-9)
        assert [rec.seq for _, rec in got[rtype]] == list(range(len(want[group])))
    for rtype, board, temps in ((GyroHk, "gyro", "temp_gyro"), (MagHk, "mag", "temp_mag")):
        hk = expected_hk(want[board], want[temps])
        assert len(hk) >= 3, "the table should exercise HK"
        assert [t for t, _ in got[rtype]] == pytest.approx([t for t, _ in hk], abs=1e-6)
        assert [rec.temp_degc for _, rec in got[rtype]] == pytest.approx(
            [v for _, v in hk], abs=TEMP_STEP / 2 + 1e-9
        )
        assert all(rec.status == 0 for _, rec in got[rtype])
    instants = sorted({t for t, _ in want["gyro"] + want["mag"]})
    obc = [t for i, t in enumerate(instants) if i == 0 or math.floor(t) > math.floor(instants[i - 1])]
    assert [t for t, _ in got[ObcTime]] == pytest.approx(obc, abs=1e-6)
    assert [rec.mission_time_s for _, rec in got[ObcTime]] == pytest.approx(obc, abs=1e-6)


def test_no_obc_leaves_out_obc_time_and_nothing_else(emulated, tmp_path):
    _, table, _ = emulated
    assert convert(table, "-o", tmp_path / "with.log") == 0
    assert convert(table, "-o", tmp_path / "bench.log", "--no-obc") == 0
    with_obc = frames(tmp_path / "with.log")
    assert any(f[0] == 0x010 for f in with_obc)
    assert frames(tmp_path / "bench.log") == [f for f in with_obc if f[0] != 0x010]


def test_temp_degc_is_both_boards_temperature_and_t_us_is_t_s_in_microseconds(tmp_path):
    lines = ["t_us,gyro_x_rad_s,gyro_y_rad_s,gyro_z_rad_s,mag_x_ut,mag_y_ut,mag_z_ut,temp_degc"]
    lines += [f"{250_000 * i},0.01,0.02,0.03,20,-5,30,{20 + i}" for i in range(12)]
    (tmp_path / "us.csv").write_text("\n".join(lines) + "\n")
    assert convert(tmp_path / "us.csv", "-o", tmp_path / "us.log") == 0
    hk = [
        (type(rec), round(t, 6), round(rec.temp_degc, 2))
        for rec, t in decoded(tmp_path / "us.log")
        if isinstance(rec, GyroHk | MagHk)
    ]
    assert hk == [(rtype, float(s), 20.0 + 4 * s) for s in range(3) for rtype in (GyroHk, MagHk)]
    seconds = [
        line.replace(f"{250_000 * i},", f"{0.25 * i},", 1).replace("t_us", "t_s", 1)
        for i, line in enumerate(lines, -1)
    ]
    (tmp_path / "s.csv").write_text("\n".join(seconds) + "\n")
    assert convert(tmp_path / "s.csv", "-o", tmp_path / "s.log") == 0
    assert frames(tmp_path / "s.log") == frames(tmp_path / "us.log")


GOOD = [
    HEADER,
    "0.0,0.01,0.02,0.03,,,,21.0,",
    "0.05,,,,20,-5,30,,19.0",
    "0.1,0.01,0.02,0.03,,,,,",
    "0.15,,,,20,-5,30,,",
]


@pytest.mark.parametrize(
    ("lines", "expected"),
    [
        ([*GOOD, "0.2,0.01,,0.03,,,,,"], "line 6: gyro_y_rad_s is empty but gyro_x_rad_s is not"),
        ([*GOOD, "0.2,,,,20,-5,,,"], "line 6: mag_z_ut is empty but mag_x_ut is not"),
        (
            [*GOOD, "0.12,,,,20,-5,30,,"],
            "line 6: t_s 0.12 is not after the previous magnetometer value's 0.15 (line 5)",
        ),
        (
            [*GOOD, "0.1,0.01,0.02,0.03,,,,,"],
            "line 6: t_s 0.1 is not after the previous gyro value's 0.1 (line 4)",
        ),
        ([*GOOD, "-0.2,0.01,0.02,0.03,,,,,"], "line 6: t_s = -0.2 (times are finite and not negative)"),
        ([*GOOD, "nan,0.01,0.02,0.03,,,,,"], "line 6: t_s = nan (times are finite and not negative)"),
        ([*GOOD, "inf,0.01,0.02,0.03,,,,,"], "line 6: t_s = inf (times are finite and not negative)"),
        ([*GOOD, ",0.01,0.02,0.03,,,,,"], "line 6: no t_s for the row's values"),
        ([*GOOD, "0.2,0.01,0.02,0.03,,,,nan,"], "line 6: temp_gyro_degc = nan is outside ±150 °C"),
        ([*GOOD, "0.2,,,,20,x,30,,"], "line 6: mag_y_ut = 'x' is not a number"),
        ([*GOOD, "0.2,,,,20,-5"], "line 6: 6 fields, the header has 9"),
        (
            [GOOD[0].replace("t_s", "t_us"), "0,0.01,0.02,0.03,,,,21,", "50000.5,,,,20,-5,30,,19"],
            "line 3: t_us = '50000.5' is not an integer count of microseconds",
        ),
        (
            [GOOD[0].replace("t_s", "t_us"), "-5,0.01,0.02,0.03,,,,21,"],
            "line 2: t_us = -5 (times are finite and not negative)",
        ),
        (
            [GOOD[0].replace("t_s", "time"), *GOOD[1:]],
            "line 1: no time column (give t_s in seconds or t_us in integer microseconds)",
        ),
        ([GOOD[0] + ",t_us", *(line + ",1" for line in GOOD[1:])], "line 1: both t_s and t_us"),
        ([GOOD[0].replace("mag_z_ut", "mag_z"), *GOOD[1:]], "line 1: no column 'mag_z_ut' beside 'mag_x_ut'"),
        (
            [GOOD[0].replace("temp_mag_degc", "temp_degc"), *GOOD[1:]],
            "line 1: both temp_degc and temp_gyro_degc",
        ),
        (
            [GOOD[0].replace("temp_mag_degc", "t_mag"), *GOOD[1:]],
            "line 1: no column 'temp_mag_degc' or temp_degc",
        ),
        ([GOOD[0], GOOD[1]], "no magnetometer values"),
        ([*GOOD, "1e9,0.01,0.02,0.03,,,,,"], "line 6: t_s = 1e9 is beyond OBC_TIME's range"),
    ],
    ids=[
        "one gyro axis empty",
        "one mag axis empty",
        "a board's time going back",
        "a board's time repeated",
        "negative time",
        "nan time",
        "infinite time",
        "no time",
        "nan temperature",
        "not a number",
        "short row",
        "fractional microseconds",
        "negative microseconds",
        "no time column",
        "two time columns",
        "an axis column missing",
        "temp_degc beside a board's own",
        "no magnetometer temperature",
        "no magnetometer sample",
        "time beyond mission time's range",
    ],
)
def test_a_bad_table_is_one_line_naming_the_file_the_line_and_the_problem(tmp_path, capsys, lines, expected):
    table = tmp_path / "lab.csv"
    table.write_text("\n".join(lines) + "\n")
    assert convert(table, "-o", tmp_path / "x.log") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"hil convert: error: {table}") and expected in err[0], err
    assert not (tmp_path / "x.log").exists()  # nothing half-written


def test_a_column_in_two_tables_is_one_line_naming_both(tmp_path, capsys):
    for name in ("a.csv", "b.csv"):
        (tmp_path / name).write_text("\n".join(GOOD) + "\n")
    assert convert(tmp_path / "a.csv", tmp_path / "b.csv", "-o", tmp_path / "x.log") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"hil convert: error: {tmp_path / 'a.csv'}, {tmp_path / 'b.csv'}: both have gyro columns (give each once)"
    ]


def test_an_unclosed_quote_is_one_line_at_its_own_line(tmp_path):
    """Before: csv's reader took the rest of the file as one cell, and past 128 KiB of it
    raised _csv.Error ("field larger than field limit"), a traceback."""
    table = tmp_path / "lab.csv"
    rest = "".join(f"{0.2 + 0.05 * i:.2f},0.01,0.02,0.03,,,,,\n" for i in range(5000))
    table.write_text("\n".join(GOOD) + '\n"0.17,0.01,0.02,0.03,,,,,\n' + rest)
    run = run_hil("convert", table, "-o", tmp_path / "x.log", timeout_s=60)
    assert run.one_line_error("convert", table).endswith("line 6: a quote not closed on its line")


def test_a_time_of_thousands_of_digits_is_one_line_without_them_all(tmp_path):
    """Before: int("9" * 4000) * 1e-6 was an OverflowError traceback."""
    table = tmp_path / "lab.csv"
    table.write_text(
        "\n".join(
            [GOOD[0].replace("t_s", "t_us"), "0,0.01,0.02,0.03,,,,21,", "9" * 4000 + ",,,,20,-5,30,,19"]
        )
    )
    run = run_hil("convert", table, "-o", tmp_path / "x.log", timeout_s=60)
    line = run.one_line_error("convert", table)
    assert "line 3: t_us = 9999" in line and "is beyond OBC_TIME's range" in line and len(line) < 400


def test_a_bad_byte_is_named_at_its_own_line_and_a_byte_order_mark_is_no_bad_byte(tmp_path, capsys):
    """Before: a bad byte was "line 1: longer than 4096 characters" (the first line of its 8 KiB);
    a spreadsheet's UTF-8 byte order mark hid the header's first column."""
    table = tmp_path / "lab.csv"
    table.write_bytes(("\n".join(GOOD) + "\n").encode() + b"0.2,,,,2\xb50,-5,30,,\n")
    assert convert(table, "-o", tmp_path / "x.log") == 2
    err = capsys.readouterr().err.strip()
    assert err == f"hil convert: error: {table}, line 6: not UTF-8 text (byte 0xb5 at column 9)"
    table.write_bytes(b"\xef\xbb\xbf" + ("\n".join(GOOD) + "\n").encode())
    assert convert(table, "-o", tmp_path / "x.log") == 0


@pytest.mark.parametrize("suffix", [".log", ".blf", ".asc"])
def test_a_capture_written_to_a_full_disk_is_one_line_naming_it(tmp_path, suffix):
    """Before: "hil convert: error: No space left on device", no file named."""
    table = tmp_path / "lab.csv"
    table.write_text(HEADER + "\n" + "".join(f"{0.1 * i:.1f},0.01,0,0,20,0,30,20,20\n" for i in range(5000)))
    full = tmp_path / f"full{suffix}"
    run = run_hil("convert", table, "-o", full, timeout_s=60, max_file_bytes=20_000)
    assert run.one_line_error("convert", full) == f"hil convert: error: {full}: File too large"


def test_a_table_converts_into_a_vendor_profile_s_frames_cantools_reads_back(tmp_path):
    """hil convert --profile: the same table as the vendor's frames (29-bit, big-endian deg/s,
    mG in other axes, both temperatures in one frame), read back by cantools; a sample beyond
    the vendor gyro's ±65.5 deg/s is refused in one line rather than clamped."""
    import cantools

    from hil.app.convert import convert_samples
    from hil.icd.profile import load_profile
    from hil.resources import EXAMPLE_VENDOR_PROFILE

    profile = load_profile(EXAMPLE_VENDOR_PROFILE)
    db = cantools.database.load_file(str(EXAMPLE_VENDOR_PROFILE.with_suffix(".dbc")))
    lines = [HEADER] + [f"{0.1 * i:.1f},0.1,-0.2,0.3,20.0,-30.0,40.0,21.5,-3.25" for i in range(30)]
    (tmp_path / "t.csv").write_text("\n".join(lines) + "\n")
    done = convert_samples(tmp_path / "t.csv", tmp_path / "v.log", profile=profile)
    with can.LogReader(tmp_path / "v.log") as reader:
        frames = [(m, db.decode_message(m.arbitration_id, m.data)) for m in reader]
    names = [db.get_message_by_frame_id(m.arbitration_id).name for m, _ in frames]
    assert names.count("IMU_GYRO") == names.count("MAG_VEC") == 30 and names.count("IMU_TEMP") == 3
    assert done.frames == len(frames) and all(m.is_extended_id for m, _ in frames)
    gyro = next(v for (m, v), n in zip(frames, names, strict=True) if n == "IMU_GYRO")
    # signals s = axesᵀ · ω_board: GX = ω_y, GY = ω_x, GZ = −ω_z, in deg/s
    assert [gyro[s] for s in ("GX", "GY", "GZ")] == pytest.approx(np.degrees([-0.2, 0.1, -0.3]), abs=0.001)
    mag = next(v for (m, v), n in zip(frames, names, strict=True) if n == "MAG_VEC")
    # MX = −b_y, MY = −b_z, MZ = b_x, in mG (1 µT = 10 mG)
    assert [mag[s] for s in ("MX", "MY", "MZ")] == pytest.approx([300.0, -400.0, 200.0], abs=0.025)
    temp = next(v for (m, v), n in zip(frames, names, strict=True) if n == "IMU_TEMP")
    assert (temp["GYRO_T"], temp["MAG_T"]) == pytest.approx((294.65, -3.25), abs=0.005)
    fast = [HEADER, "0.0,1.5,0,0,20,0,0,20,20"]  # 86 deg/s: within the ICD's ±2 rad/s, not the vendor's
    (tmp_path / "fast.csv").write_text("\n".join(fast) + "\n")
    with pytest.raises(
        HilError, match=r"a gyro sample of 1.5 rad/s is beyond ±1.14\d* rad/s, the range of IMU_GYRO"
    ):
        convert_samples(tmp_path / "fast.csv", tmp_path / "f.log", profile=profile)
