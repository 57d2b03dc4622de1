"""asammdf imported only when an MF4 capture is read or written.

python-can imports asammdf (and with it pandas) at ``import can`` whenever asammdf is
installed: about 1 s of every process that touches a bus here, ten times that in the vcan
suite's emulated VM. So ``hil`` hides asammdf from python-can's import (:func:`defer_asammdf`,
run by ``hil/__init__.py`` before anything imports can) and, before the first MF4 file,
re-runs python-can's ``can.io.mf4`` with it (:func:`load_asammdf`). Re-running a module fills
its own namespace again, which is where the MF4Reader and MF4Writer python-can registered
look asammdf up, so they work from then on.
"""

from __future__ import annotations

import importlib
import importlib.util
import struct
import sys


def defer_asammdf() -> None:
    """Until :func:`load_asammdf`, ``import asammdf`` fails (python-can then records it as absent).
    Only before python-can is imported, and only where asammdf is installed."""
    if "can" in sys.modules or "asammdf" in sys.modules:
        return
    if importlib.util.find_spec("asammdf") is not None:
        sys.modules["asammdf"] = None  # type: ignore[assignment]  # Python's own "not importable" mark


def load_asammdf() -> None:
    """Make python-can's MF4 reader and writer work (a no-op once done, or if never deferred)."""
    if "asammdf" in sys.modules and sys.modules["asammdf"] is None:
        del sys.modules["asammdf"]
        import can.io.mf4

        importlib.reload(can.io.mf4)


# An MDF 4 file is blocks joined by 64-bit links ("##XX", reserved, length, link count, links):
# asammdf bounds each link by the file's size but follows the chains without remembering
# where it has been, so a file whose chain of channels or groups loops back holds it forever.
# Those chains are walked here first, each block at most once. Per block id, the links that
# are chains of blocks (the next block and the first child), by position among its links.
IDENTIFICATION_BYTES = 64
BLOCK_HEAD = struct.Struct("<4s4xQQ")
LINK = struct.Struct("<Q")
CHAIN_LINKS = {
    b"##HD": (0,),  # first data group
    b"##DG": (0, 1, 2),  # next data group, first channel group, data
    b"##CG": (0, 1),  # next channel group, first channel
    b"##CN": (0, 1, 5),  # next channel, its composition, its signal data
    b"##DL": (0,),  # next data list (its data blocks hold no links to follow)
    b"##HL": (0,),  # first data list
    b"##LD": (0,),  # next list
}


def check_mf4_links(data: bytes, name: object) -> None:
    """Refuse (ValueError naming ``name`` and the offset) an MDF 4 file whose block chains
    leave the file, overlap their own headers or loop; files asammdf would read pass."""
    if data[:8] != b"MDF     " or not data[8:9].startswith(b"4"):
        raise ValueError(f"{name}: not an MDF 4 file (an MF4 capture starts with 'MDF     4.')")
    seen: set[int] = set()
    todo = [IDENTIFICATION_BYTES]
    while todo:
        at = todo.pop()
        if at in seen:
            raise ValueError(f"{name}: the MF4 block chains loop back to offset {at}")
        seen.add(at)
        if at < IDENTIFICATION_BYTES or at + BLOCK_HEAD.size > len(data):
            raise ValueError(f"{name}: an MF4 link points outside the file (offset {at})")
        block_id, length, links = BLOCK_HEAD.unpack_from(data, at)
        if length < BLOCK_HEAD.size + LINK.size * links or at + length > len(data):
            raise ValueError(f"{name}: the MF4 block at offset {at} does not fit its length")
        for index in CHAIN_LINKS.get(block_id, ()):
            if index < links:
                target = LINK.unpack_from(data, at + BLOCK_HEAD.size + LINK.size * index)[0]
                if target:
                    todo.append(target)
