"""The vcan suite's fixtures: the processes on vcan0 (livebus.Live), and each test's files
kept where ``HIL_VCAN_ARTIFACTS`` says (ci/vcan/vm.py points it at the VM's results share),
so a failure in the VM can be read on the host."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from livebus import STUDY_RUN_S, VCAN0, VCAN0_REQUIRED, Live


@pytest.fixture(autouse=True, scope="session")
def vcan0_when_required():
    if VCAN0_REQUIRED and not VCAN0.exists():
        pytest.fail("HIL_VCAN_REQUIRED is set (ci/vcan/vm.py), and this machine has no vcan0", pytrace=False)


@pytest.fixture
def live():
    helper = Live()
    yield helper
    helper.close()


@pytest.fixture(autouse=True)
def keep_artifacts(request, tmp_path):
    yield
    target = os.environ.get("HIL_VCAN_ARTIFACTS")
    if target:
        shutil.copytree(tmp_path, Path(target) / request.node.name, dirs_exist_ok=True)


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    """A failure's report printed as it happens: a VM cut short by its timeout never reaches
    pytest's summary at the end, and its console is all CI shows."""
    if report.failed:
        print(f"\n{report.nodeid} failed ({report.when}):\n{report.longreprtext}\n", flush=True)


@pytest.fixture(scope="session")
def study_run_90s(tmp_path_factory):
    """The in-process run of the seed scenario for 90 s with the study's filter (the service's,
    livebus), against which the live runs are judged: made once, each process costing the VM
    minutes of Python."""
    from hil.app.pipeline import run_in_process
    from hil.config.filter import load_filter
    from hil.config.scenario import load_scenario, with_overrides
    from hil.resources import SEED_SCENARIO

    seed = load_scenario(SEED_SCENARIO)
    folder = tmp_path_factory.mktemp("inproc")
    result = run_in_process(
        with_overrides(seed, simulation={"duration_s": STUDY_RUN_S}), load_filter(), folder, rerun_target=None
    )
    return result, folder
