"""The ICD's end-to-end CRC: CRC-8/SAE-J1850 over the data ID and payload bytes 0..6."""

from __future__ import annotations

import numpy as np

from hil.jit import jit


def _crc8_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


CRC8_TABLE = np.array(_crc8_table(0x1D), dtype=np.uint8)


@jit
def crc8_update(crc: int, data: np.ndarray, n: int, table: np.ndarray) -> int:
    """CRC-8/SAE-J1850's register after ``data[:n]`` (poly 0x1D by ``table``, not reflected)."""
    for b in range(n):
        crc = table[crc ^ data[b]]
    return crc


@jit
def e2e_crc_of(frame_id: int, data: np.ndarray, table: np.ndarray) -> int:
    """The ICD's CRC: over the 11-bit identifier as little-endian uint16, then bytes 0..6."""
    crc = table[0xFF ^ (frame_id & 0xFF)]
    crc = table[crc ^ ((frame_id >> 8) & 0xFF)]
    return crc8_update(crc, data, 7, table) ^ 0xFF


def crc8_sae_j1850(data: bytes | bytearray, crc: int = 0xFF) -> int:
    """CRC-8/SAE-J1850: poly 0x1D, init 0xFF, not reflected, xorout 0xFF."""
    raw = np.frombuffer(bytes(data), np.uint8)
    return int(crc8_update(crc, raw, len(raw), CRC8_TABLE)) ^ 0xFF


def e2e_crc(arbitration_id: int, payload7: bytes | bytearray) -> int:
    """:func:`e2e_crc_of` for Python callers."""
    return int(e2e_crc_of(arbitration_id, np.frombuffer(bytes(payload7[:7]), np.uint8), CRC8_TABLE))
