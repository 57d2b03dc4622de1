"""hil.icd.canopen_layouts against the canopen library's own encoder: every layout read from
profiles/example-imu.eds extracts, by plain bit arithmetic done here, the raw value canopen's
PDO maps packed; the three ways to name an object agree; the errors a user can cause are one
line naming the file, the key and the value; the TIME layouts read canopen's TIME format back."""

from __future__ import annotations

import math
import re
import tomllib
from datetime import UTC, datetime, timedelta
from pathlib import Path

import can
import numpy as np
import pytest
from canopen import timestamp
from canopen_peer import (
    CANOPEN_EPOCH,
    CANOPEN_PROFILE,
    IMU_EDS,
    NODE_ID,
    icd_to_canopen,
    time_frame,
    tpdo_frames,
)

from hil.errors import ProfileError
from hil.icd.canopen_layouts import PdoSignal, load_od, object_signal, time_signals
from hil.icd.layouts import SignalLayout

WHERE = "example-canopen.toml: canopen.eds"
PROFILE = tomllib.loads(CANOPEN_PROFILE.read_text(encoding="utf-8"))
GYRO_REFS = PROFILE["gyro"]["objects"]
MAG_REFS = PROFILE["mag"]["objects"]
TEMP_REFS = [PROFILE["gyro"]["temperature"]["object"], PROFILE["mag"]["temperature"]["object"]]
STATUS_REFS = [PROFILE["gyro"]["temperature"]["status"], PROFILE["mag"]["temperature"]["status"]]
SKY = Path(__file__).resolve().parents[2] / "data" / "foreign" / "sky-1200.log"
SKY_EPOCH = "2026-04-10T06:02:00.000000Z"  # sky-1200.json


@pytest.fixture(scope="module")
def od():
    return load_od(IMU_EDS, NODE_ID, WHERE)


def signal(od, ref, key="gyro.objects", eds=IMU_EDS, node_id=NODE_ID) -> PdoSignal:
    return object_signal(od, eds, node_id, ref, key)


def extract(data: bytes, sig: SignalLayout) -> int:
    """A little-endian signal's raw integer, by the book: the frame as one little-endian
    integer, shifted, masked, and sign-extended if signed."""
    word = int.from_bytes(data, "little")
    raw = (word >> sig.start_bit) & ((1 << sig.length) - 1)
    return raw - (1 << sig.length) if sig.signed and raw >> (sig.length - 1) else raw


def edited_eds(tmp_path: Path, edits: dict[tuple[str, str], str], name: str = "example-imu.eds") -> Path:
    """A copy of example-imu.eds with ``(section, key) → value`` set (added to the section if absent)."""
    out: list[str] = []
    section, pending = "", dict(edits)

    def add_missing() -> None:
        out.extend(f"{k}={pending.pop((s, k))}" for s, k in list(pending) if s == section)

    for line in IMU_EDS.read_text(encoding="utf-8").splitlines():
        key = line.partition("=")[0]
        if m := re.fullmatch(r"\[(\w+)\]", line):
            add_missing()
            section = m[1]
        elif (section, key) in pending:
            line = f"{key}={pending.pop((section, key))}"
        out.append(line)
    add_missing()
    assert not pending, pending
    path = tmp_path / name
    path.write_text("\n".join(out) + "\n", encoding="utf-8")
    return path


# -- the board's layouts


def test_the_board_s_tpdos_as_the_eds_maps_them(od) -> None:
    expected = {  # ref: (cob_id, pdo, dlc, start_bit, length, signed, raw_min, raw_max, transmission)
        "GyroRate.X": (0x192, "TPDO1", 6, 0, 16, True, -32768, 32767, "sync"),
        "GyroRate.Z": (0x192, "TPDO1", 6, 32, 16, True, -32768, 32767, "sync"),
        "MagField.Y": (0x292, "TPDO2", 6, 16, 16, True, -32768, 32767, "event"),
        "Temperature.Gyro": (0x392, "TPDO3", 6, 0, 16, True, -4000, 12500, "event"),  # LowLimit/HighLimit
        "Temperature.Mag": (0x392, "TPDO3", 6, 16, 16, True, -4000, 12500, "event"),
        "GyroStatus": (0x392, "TPDO3", 6, 32, 8, False, 0, 255, "event"),
        "MagStatus": (0x392, "TPDO3", 6, 40, 8, False, 0, 255, "event"),
    }
    for ref, (cob, pdo, dlc, start, length, signed, lo, hi, trans) in expected.items():
        got = signal(od, ref)
        assert (got.cob_id, got.pdo_name, got.dlc, got.transmission) == (cob, pdo, dlc, trans), ref
        assert got.signal == SignalLayout(ref, start, length, signed, 1.0, 0.0, lo, hi), ref


def test_every_layout_extracts_what_canopen_packed(od) -> None:
    """Random raw values, the range ends first, into frames made by canopen's PDO maps
    (tests/canopen_peer.py); each profile object's layout reads its value back."""
    gyro, mag = ([signal(od, r) for r in refs] for refs in (GYRO_REFS, MAG_REFS))
    temps, status = ([signal(od, r) for r in refs] for refs in (TEMP_REFS, STATUS_REFS))
    rng = np.random.default_rng(20270115)
    n = 300

    def draw(sigs: list[PdoSignal]) -> np.ndarray:
        cols = []
        for s in sigs:
            lo, hi = s.signal.raw_min, s.signal.raw_max
            ends = [lo, hi, 0, -1 if lo < 0 else 1, lo + 1, hi - 1]
            cols.append(np.concatenate([ends, rng.integers(lo, hi, n - len(ends), endpoint=True)]))
        return np.stack(cols, axis=1)

    values = {"gyro": draw(gyro), "mag": draw(mag), "temps": draw(temps), "status": draw(status)}
    stamps = np.arange(n) * 0.1
    frames = tpdo_frames(
        IMU_EDS, NODE_ID, values["gyro"], values["mag"], values["temps"], stamps, values["status"]
    )
    assert len(frames) == 3 * n
    layouts = {"gyro": gyro, "mag": mag, "temps": temps, "status": status}
    checked = 0
    for i in range(n):
        for frame in frames[3 * i : 3 * i + 3]:
            assert frame.timestamp == stamps[i] and not frame.is_extended_id
            for what, sigs in layouts.items():
                for k, s in enumerate(sigs):
                    if s.cob_id == frame.arbitration_id:
                        assert frame.dlc == len(frame.data) == s.dlc
                        assert extract(bytes(frame.data), s.signal) == values[what][i, k], (what, k, i)
                        checked += 1
    assert checked == n * 10


@pytest.mark.parametrize(
    "forms",
    [
        ["GyroRate.X", "0x6000:01", "6000:01", "0x6000:0x01", "0x6000:1", [0x6000, 1]],
        ["MagField.Z", "0x6001:03", [0x6001, 3]],
        ["Temperature.Mag", "0x6002:02", [0x6002, 2]],
        ["GyroStatus", "0x6003", 0x6003, [0x6003, 0], "0x6003:00"],  # a plain variable
    ],
)
def test_names_and_indices_give_the_same_signal(od, forms) -> None:
    got = {signal(od, ref) for ref in forms}
    assert len(got) == 1


def test_node_id_resolves_nodeid_in_the_cob_ids() -> None:
    od20 = load_od(IMU_EDS, 0x20, WHERE)
    assert [
        signal(od20, r, node_id=0x20).cob_id for r in ("GyroRate.X", "MagField.X", "Temperature.Gyro")
    ] == [
        0x1A0,
        0x2A0,
        0x3A0,
    ]


def test_a_dcf_s_parameter_values_win(tmp_path) -> None:
    dcf = edited_eds(
        tmp_path, {("1801sub1", "ParameterValue"): "0x2C0", ("1801sub2", "ParameterValue"): "5"}, "imu.dcf"
    )
    got = signal(load_od(dcf, NODE_ID, WHERE), "MagField.X", eds=dcf)
    assert (got.cob_id, got.transmission) == (0x2C0, "sync")


def test_canopen_s_factor_extension_is_the_scale(tmp_path) -> None:
    """Factor= is not CiA 306, but canopen reads it; then it is the signal's scale."""
    eds = edited_eds(tmp_path, {("6000sub1", "Factor"): "0.004"})
    got = signal(load_od(eds, NODE_ID, WHERE), "GyroRate.X", eds=eds)
    assert got.signal.scale == 0.004 and got.signal.value_of(-250) == pytest.approx(-1.0)


# -- errors: one line, naming the file, the key and the value


def one_line(exc: pytest.ExceptionInfo[ProfileError]) -> str:
    text = str(exc.value)
    assert "\n" not in text
    return text


@pytest.mark.parametrize(
    ("ref", "problem"),
    [
        ("0x6001:04", "0x6001:04 is not in the object dictionary"),
        ([0x6001, 4], "0x6001:04 is not in the object dictionary"),
        ("0x7000:01", "0x7000:01 is not in the object dictionary"),
        ("GyroRate.W", "GyroRate.W is not in the object dictionary"),
        ("NoSuchThing", "NoSuchThing is not in the object dictionary"),
        ("0x6003:01", "0x6003:01 is not in the object dictionary"),  # a plain variable has no entries
        ("Producer heartbeat time", "Producer heartbeat time is mapped by no TPDO"),
        ("0x1017", "0x1017 is mapped by no TPDO"),
        ("0x6000:00", "0x6000:00 is mapped by no TPDO"),
        (
            "GyroRate",
            "GyroRate is a whole record: name one of its entries (GyroRate.X, GyroRate.Y, GyroRate.Z)",
        ),
        (1.5, '1.5 is not an object: expected "0xIIII:SS", [index, subindex] or an EDS name'),
        (True, 'True is not an object: expected "0xIIII:SS", [index, subindex] or an EDS name'),
        ([0x6000], '[24576] is not an object: expected "0xIIII:SS", [index, subindex] or an EDS name'),
        ([0x6000, 256], "[24576, 256] is not an object: the index is 16 bits, the subindex 8"),
    ],
)
def test_a_bad_object_is_one_line(od, ref, problem) -> None:
    with pytest.raises(ProfileError) as exc:
        signal(od, ref, key="mag.objects")
    assert one_line(exc) == f"{IMU_EDS}: mag.objects: {problem}"


@pytest.mark.parametrize(
    ("edits", "ref", "problem"),
    [
        (
            {("1801sub1", "DefaultValue"): "$NODEID+0x80000280"},
            "MagField.X",
            "is mapped only by TPDO2, disabled (bit 31 of the COB-ID)",
        ),
        (
            {("6001sub1", "DataType"): "0x0008", ("1A01sub1", "DefaultValue"): "0x60010120"},
            "MagField.X",
            "is REAL32: REAL32 not supported (the codec reads integers)",
        ),
        (
            {("1A01sub2", "DefaultValue"): "0x60050110"},
            "MagField.Z",
            "is in TPDO2, whose mapping 0x1A01:02 names 0x6005:01, not in the object dictionary",
        ),
        (
            {
                ("6001sub1", "DataType"): "0x0004",
                ("6001sub2", "DataType"): "0x0004",
                ("1A01sub1", "DefaultValue"): "0x60010120",
                ("1A01sub2", "DefaultValue"): "0x60010220",
            },
            "MagField.X",
            "is in TPDO2, which maps 80 bits: more than a CAN frame's 64",
        ),
        (
            {("1800sub2", "DefaultValue"): "252"},
            "GyroRate.X",
            "is in TPDO1, whose transmission type 252 is not sync (0..240) or event (254, 255)",
        ),
        (
            {("1800sub1", "DefaultValue"): "$NODEID+0x20000180"},
            "GyroRate.X",
            "is in TPDO1, whose COB-ID 0x192 is a 29-bit identifier: not supported",
        ),
        (
            {("6002sub1", "LowLimit"): "100", ("6002sub1", "HighLimit"): "50"},
            "Temperature.Gyro",
            "has an empty range (LowLimit 100, HighLimit 50)",
        ),
    ],
)
def test_a_bad_tpdo_is_one_line(tmp_path, edits, ref, problem) -> None:
    eds = edited_eds(tmp_path, edits)
    od = load_od(eds, NODE_ID, WHERE)
    with pytest.raises(ProfileError) as exc:
        signal(od, ref, key="mag.objects", eds=eds)
    assert one_line(exc) == f"{eds}: mag.objects: {ref} {problem}"


def test_a_missing_eds_is_one_line(tmp_path) -> None:
    missing = tmp_path / "nope.eds"
    with pytest.raises(ProfileError) as exc:
        load_od(missing, NODE_ID, WHERE)
    assert one_line(exc) == f"{WHERE}: {missing}: cannot read the EDS (No such file or directory)"


@pytest.mark.parametrize(
    ("name", "text", "problem"),
    [
        ("bad.eds", "not an ini file\n", "not a readable EDS (File contains no section headers."),
        (
            "bad.eds",
            "[DeviceInfo]\n[6000sub1]\nParameterName=X\n",
            "not a readable EDS (",
        ),  # a sub-entry with no object
        ("imu.txt", "[FileInfo]\n", "expected an EDS or DCF file (.eds, .dcf)"),
    ],
)
def test_an_unreadable_eds_is_one_line(tmp_path, name, text, problem) -> None:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ProfileError) as exc:
        load_od(path, NODE_ID, WHERE)
    assert one_line(exc).startswith(f"{WHERE}: {path}: {problem}")


@pytest.mark.parametrize("node_id", [0, 128, True])
def test_a_bad_node_id_is_one_line(node_id) -> None:
    with pytest.raises(ProfileError) as exc:
        load_od(IMU_EDS, node_id, WHERE)
    assert one_line(exc) == f"{WHERE}: node id {node_id!r} is not a CANopen node id (1..127)"


# -- the TIME object


def read_time(frame: can.Message) -> datetime:
    cob_id, dlc, ms, days = time_signals()
    assert frame.arbitration_id == cob_id and frame.dlc == len(frame.data) == dlc
    data = bytes(frame.data)
    return datetime(1984, 1, 1, tzinfo=UTC) + timedelta(
        days=extract(data, days), milliseconds=extract(data, ms)
    )


def test_time_signals_read_canopen_s_time_frames_back() -> None:
    assert datetime(1984, 1, 1, tzinfo=UTC) == CANOPEN_EPOCH  # canopen's OFFSET
    rng = np.random.default_rng(7)
    whens = [
        datetime(1984, 1, 1, tzinfo=UTC),
        datetime(1984, 1, 1, 23, 59, 59, 999000, tzinfo=UTC),
        datetime(2026, 4, 10, 6, 2, tzinfo=UTC),
        datetime(2163, 6, 5, 23, 59, 59, 999000, tzinfo=UTC),  # day 65535, the last
        *(
            datetime(1984, 1, 1, tzinfo=UTC) + timedelta(milliseconds=int(x))
            for x in rng.integers(0, 65536 * 86_400_000, 200)
        ),
    ]
    for when in whens:
        frame = time_frame(when, 12.5)
        assert frame.timestamp == 12.5 and read_time(frame) == when
        assert bytes(frame.data)[3] >> 4 == 0  # the 4 reserved bits
    # sub-millisecond parts are truncated, as a clock reads
    assert (
        read_time(time_frame(datetime(2026, 4, 10, 6, 2, 0, 999999, tzinfo=UTC), 0.0)).microsecond == 999000
    )


def test_time_frame_matches_canopen_s_time_producer() -> None:
    """TimeProducer.transmit packs int(seconds * 1000) of a float Unix time; nudged by half a
    millisecond past the float's truncation it sends the same bytes as time_frame."""
    sent = []

    class Net:
        def send_message(self, cob_id: int, data: bytes) -> None:
            sent.append((cob_id, bytes(data)))

    when = datetime(2027, 1, 15, 12, 34, 56, 123000, tzinfo=UTC)
    timestamp.TimeProducer(Net()).transmit(when.timestamp() + 0.0005)
    frame = time_frame(when, 0.0)
    assert sent == [(frame.arbitration_id, bytes(frame.data))]


# -- the converter: an ICD capture as the node's frames


def test_icd_to_canopen_round_trip(tmp_path, od) -> None:
    """sky-1200 rewritten by canopen_peer, read back with the layouts and the profile's units,
    axes and scales: the ICD's board vectors within half a raw step, the mission time within a
    millisecond, no estimate frames."""
    dst = tmp_path / "sky-canopen.log"
    written = icd_to_canopen(SKY, dst, IMU_EDS, NODE_ID, SKY_EPOCH)
    with can.LogReader(SKY) as r:
        src = list(r)
    with can.LogReader(dst) as r:
        out = list(r)
    assert written == len(out) > 0
    ids = {m.arbitration_id for m in out}
    assert ids == {0x100, 0x192, 0x292, 0x392}
    by_id = {fid: [m for m in src if m.arbitration_id == fid] for fid in (0x010, 0x0A0, 0x0A1, 0x0B0)}
    got = {fid: [m for m in out if m.arbitration_id == fid] for fid in ids}
    assert [len(got[f]) for f in (0x100, 0x192, 0x292, 0x392)] == [
        len(by_id[f]) for f in (0x010, 0x0A0, 0x0B0, 0x0A1)
    ]

    import cantools

    icd = cantools.database.load_file(Path(__file__).resolve().parents[3] / "dbc" / "adcs.dbc")
    epoch = datetime.fromisoformat(SKY_EPOCH)
    for a, b in zip(by_id[0x010], got[0x100], strict=True):
        mission = icd.decode_message(0x010, a.data)["MISSION_TIME"]
        assert b.timestamp == a.timestamp
        assert 0 <= mission - (read_time(b) - epoch).total_seconds() < 1e-3

    for icd_id, cob, refs, names, section, to_icd in (
        (0x0A0, 0x192, GYRO_REFS, ("RATE_X", "RATE_Y", "RATE_Z"), "gyro", math.radians(1e-3)),
        (0x0B0, 0x292, MAG_REFS, ("FIELD_X", "FIELD_Y", "FIELD_Z"), "mag", 1e-3),
    ):
        sigs = [signal(od, r).signal for r in refs]
        axes, scale = np.array(PROFILE[section]["axes"], dtype=float), PROFILE[section]["scale"]
        step = scale * to_icd  # one raw count in the ICD's unit
        for a, b in zip(by_id[icd_id], got[cob], strict=True):
            board = np.array([icd.decode_message(icd_id, a.data)[k] for k in names])
            s = np.array([extract(bytes(b.data), sig) for sig in sigs]) * step
            assert np.abs(axes @ s - board).max() <= step / 2 + 1e-9

    gyro_t = signal(od, TEMP_REFS[0]).signal
    for a, b in zip(by_id[0x0A1], got[0x392], strict=True):
        assert extract(bytes(b.data), gyro_t) * 0.01 == pytest.approx(
            icd.decode_message(0x0A1, a.data)["TEMP"], abs=0.005
        )
