"""Which bus profile a run uses: the command's ``--profile``, else the filter file's
``[service] profile``, else the ICD's; its load notes said once."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from hil.config.filter import FilterConfig
from hil.errors import HilError
from hil.icd.profile import BusProfile, load_profile
from hil.icd.records import ObcTime

CANOPEN_TIME_EPOCH = "1984-01-01T00:00:00Z"  # CiA 301's TIME_OF_DAY counts from here


def profile_for(
    path: str | Path | None,
    cfg: FilterConfig | None = None,
    *,
    epoch_utc: str = "",
    say: Callable[[str], None] | None = None,
) -> BusProfile:
    """The run's profile. ``epoch_utc``: the epoch a CANopen TIME clock is mapped through
    (default the filter's ``model.epoch_utc``)."""
    chosen = path or (cfg.service.profile if cfg is not None else "") or None
    profile = load_profile(chosen, epoch_utc or (cfg.model.epoch_utc if cfg is not None else ""))
    if cfg is not None and cfg.service.clock == "obc" and not profile.codec.carries(ObcTime):
        raise HilError(
            f'{cfg.source}: service.clock = "obc" (or --clock obc) needs a mission-time message, '
            f"and the bus profile {profile.path.name} has none ([clock]): use auto or bus"
        )
    for note in profile.notes:
        if say is not None:
            say(note)
    return profile
