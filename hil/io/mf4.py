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
