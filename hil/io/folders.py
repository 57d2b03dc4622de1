"""Output folders: made if need be, or one line saying why not."""

from __future__ import annotations

from pathlib import Path

from hil.errors import HilError


def ensure_folder(path: str | Path) -> Path:
    """An output folder that exists (made if need be), or one clear error."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise HilError(f"{p}: exists and is not a folder") from None
    except OSError as exc:
        raise HilError(f"{p}: cannot create folder ({exc.strerror})") from None
    return p
