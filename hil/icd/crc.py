"""CRCs a frame may carry: the ICD's end-to-end CRC-8/SAE-J1850 and the others a bus profile
may name (``crc_kind``), table-driven so the compiled codec checks them per frame."""

from __future__ import annotations

import numpy as np

from hil.jit import jit


def _crc_table(poly: int, width: int) -> tuple[int, ...]:
    """The MSB-first (not reflected) lookup table of a CRC of ``width`` bits."""
    top, mask = 1 << (width - 1), (1 << width) - 1
    table = []
    for byte in range(256):
        crc = byte << (width - 8)
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & mask if crc & top else (crc << 1) & mask
        table.append(crc)
    return tuple(table)


# name: (width, poly, init, xorout); all MSB-first. The catalogue's check values are tested.
CRC_PARAMS = {
    "crc8-sae-j1850": (8, 0x1D, 0xFF, 0xFF),
    "crc8-autosar": (8, 0x2F, 0xFF, 0xFF),
    "crc8-smbus": (8, 0x07, 0x00, 0x00),
    "crc16-ccitt": (16, 0x1021, 0xFFFF, 0x0000),  # CRC-16/CCITT-FALSE
}
CRC_NAMES: tuple[str, ...] = tuple(CRC_PARAMS)
# Row k of CRC_TABLES is crc kind k + 1's table (0 means no CRC); CRC_SPEC its width, init, xorout.
CRC_TABLES = np.array([_crc_table(p, w) for w, p, _, _ in CRC_PARAMS.values()], dtype=np.int64)
CRC_SPEC = np.array([(w, i, x) for w, _, i, x in CRC_PARAMS.values()], dtype=np.int64)


@jit
def crc_byte(crc: int, byte: int, width: int, table: np.ndarray) -> int:
    """The register after one more byte."""
    if width == 8:
        return table[crc ^ byte]
    return ((crc << 8) & 0xFFFF) ^ table[((crc >> 8) ^ byte) & 0xFF]


@jit
def frame_crc(
    kind: int, frame_id: int, id_bytes: int, data: np.ndarray, dlc: int, skip_at: int, skip_n: int,
    tables: np.ndarray, spec: np.ndarray,
) -> int:  # fmt: skip
    """CRC kind ``kind`` (1-based row of CRC_TABLES) over the identifier's ``id_bytes``
    little-endian bytes, then ``data[:dlc]`` without the ``skip_n`` bytes at ``skip_at`` (the
    CRC's own)."""
    table = tables[kind - 1]
    width, crc = spec[kind - 1, 0], spec[kind - 1, 1]
    for b in range(id_bytes):
        crc = crc_byte(crc, (frame_id >> (8 * b)) & 0xFF, width, table)
    for b in range(dlc):
        if skip_at <= b < skip_at + skip_n:
            continue
        crc = crc_byte(crc, data[b], width, table)
    return crc ^ spec[kind - 1, 2]


def crc_of(name: str, payload: bytes | bytearray) -> int:
    """CRC ``name`` of ``payload``, for Python callers and the catalogue's check values."""
    raw = np.frombuffer(bytes(payload), np.uint8)
    kind = CRC_NAMES.index(name) + 1
    return int(frame_crc(kind, 0, 0, raw, len(raw), 0, 0, CRC_TABLES, CRC_SPEC))


def crc8_sae_j1850(data: bytes | bytearray, crc: int = 0xFF) -> int:
    """CRC-8/SAE-J1850: poly 0x1D, init 0xFF, not reflected, xorout 0xFF."""
    table = CRC_TABLES[CRC_NAMES.index("crc8-sae-j1850")]
    for b in bytes(data):
        crc = int(table[crc ^ b])
    return crc ^ 0xFF


def e2e_crc(arbitration_id: int, payload7: bytes | bytearray) -> int:
    """The ICD's CRC: CRC-8/SAE-J1850 over the 11-bit identifier as little-endian uint16,
    then bytes 0..6."""
    return crc8_sae_j1850(bytes([arbitration_id & 0xFF, (arbitration_id >> 8) & 0xFF]) + bytes(payload7[:7]))
