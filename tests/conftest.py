"""Shared fixtures. Every test fails if it leaves a virtual CAN bus open."""

from __future__ import annotations

import pytest
from can.interfaces import virtual

from hil.config.scenario import Scenario, load_scenario, with_overrides
from hil.icd.codec import Codec
from hil.resources import SEED_SCENARIO


@pytest.fixture(autouse=True)
def no_bus_left_open():
    before = set(virtual.channels)
    yield
    leaked = set(virtual.channels) - before
    assert not leaked, f"virtual CAN channels left open: {sorted(map(str, leaked))}"


@pytest.fixture(scope="session")
def seed() -> Scenario:
    return load_scenario(SEED_SCENARIO)


@pytest.fixture(scope="session")
def codec() -> Codec:
    return Codec.load()


@pytest.fixture(scope="session")
def noiseless(seed: Scenario) -> Scenario:
    """The seed scenario with every random term off, so readings can be predicted exactly."""
    return with_overrides(
        seed,
        simulation={"duration_s": 30.0, "truth_rate_hz": 20.0},
        gyro={"noise_rad_s": 0.0, "temp_noise_degc": 0.0},
        mag={"noise_ut": 0.0, "temp_noise_degc": 0.0},
    )
