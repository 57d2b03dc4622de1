"""Shared fixtures. Every test fails if it leaves a virtual CAN bus open.

Hypothesis runs with one of the profiles below: ``HYPOTHESIS_PROFILE=long`` (or pytest's own
``--hypothesis-profile=long``) runs every property with 100 times its examples, by hand.
"""

from __future__ import annotations

import os

import pytest
from can.interfaces import virtual
from hypothesis import settings

from hil.config.scenario import Scenario, load_scenario, with_overrides
from hil.icd.codec import Codec
from hil.icd.profile import icd_codec
from hil.resources import SEED_SCENARIO

# No deadline: a property's first example may compile its kernels (numba). "ci" is the profile
# Hypothesis loads itself where CI is set (derandomized: CI fails on code, not on luck).
settings.register_profile("default", settings.get_profile("default"), deadline=None)
settings.register_profile("ci", settings.get_profile("ci"), deadline=None)
settings.register_profile("long", settings.get_profile("default"), deadline=None, max_examples=10_000)
if "HYPOTHESIS_PROFILE" in os.environ:
    settings.load_profile(os.environ["HYPOTHESIS_PROFILE"])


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
    return icd_codec()


@pytest.fixture(scope="session")
def noiseless(seed: Scenario) -> Scenario:
    """The seed scenario with every random term off, so readings can be predicted exactly."""
    return with_overrides(
        seed,
        simulation={"duration_s": 30.0, "truth_rate_hz": 20.0},
        gyro={"noise_rad_s": 0.0, "temp_noise_degc": 0.0},
        mag={"noise_ut": 0.0, "temp_noise_degc": 0.0},
    )
