"""The files the package ships: the DBC, the bus profiles, the scenario and filter files.

They are top-level folders of the repository (``dbc/``, ``profiles/``, ``scenarios/``,
``filters/``) and data packages of the wheel (``hil.dbc``, ``hil.profiles``, ``hil.scenarios``,
``hil.filters``, mapped from
those folders in pyproject.toml), so the same lookup works from a checkout, an editable
install and a plain ``pip install``.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path


def shipped(package: str, name: str) -> Path:
    """The path of a shipped file, e.g. ``shipped("hil.filters", "seed.toml")``: a real file
    (wheels install as folders), so relative paths inside it resolve beside it."""
    return Path(str(files(package).joinpath(name)))


DEFAULT_DBC = shipped("hil.dbc", "adcs.dbc")
# The ICD as a bus profile (docs/bus-profiles.md): every command's default bus.
DEFAULT_PROFILE = shipped("hil.profiles", "icd.toml")
# Worked examples (docs/bus-profiles.md): a vendor's DBC, and a CANopen node's EDS.
EXAMPLE_VENDOR_PROFILE = shipped("hil.profiles", "example-vendor.toml")
EXAMPLE_CANOPEN_PROFILE = shipped("hil.profiles", "example-canopen.toml")
SEED_SCENARIO = shipped("hil.scenarios", "seed.toml")
DEFAULT_FILTER = shipped("hil.filters", "seed.toml")  # the study's filter: the demo's
# The filter for real boards (gyro bias and hard iron estimated): hil estimate's and hil replay's.
FLIGHT_FILTER = shipped("hil.filters", "flight.toml")
# A 3U in a sun-synchronous orbit from a TLE, the IGRF-14, boards with calibration residuals.
LEO_IGRF_SCENARIO = shipped("hil.scenarios", "leo-igrf.toml")
