"""``--rerun``'s argument (``hil replay``, ``hil estimate``): checked where it is parsed, so a
refused one leaves nothing made, no run folder and no folder of its own."""

from __future__ import annotations

import argparse
import os
import stat
from pathlib import Path


def rerun_target(text: str) -> str:
    """``--rerun``'s value as given (``file``, the default, is the run folder's run.rrd);
    ``save:PATH`` only into a folder that exists: a missing one is a slip (a typo'd path),
    never made, and is refused here, before any run folder is."""
    kind, sep, path = text.partition(":")
    if kind != "save" or not sep:
        return text  # spawn, connect:URL, none: checked when the recording is opened
    if not path:
        raise argparse.ArgumentTypeError("expected save:PATH, got 'save:' with no PATH")
    folder = Path(path).parent
    try:
        found = os.stat(folder)
    except FileNotFoundError:
        raise argparse.ArgumentTypeError(
            f"{path}: no folder {folder} (a missing folder is never made; make it first)"
        ) from None
    except OSError as exc:  # a name too long, a loop of links: said, not a traceback
        raise argparse.ArgumentTypeError(f"{path}: {exc.strerror}") from None
    if not stat.S_ISDIR(found.st_mode):
        raise argparse.ArgumentTypeError(f"{path}: {folder} is not a folder")
    return text
