"""requirements.lock holds every requirement of pyproject.toml (the dependencies and the test
extras dev.py installs), each pinned to a version within pyproject's bounds: dev.py installs the
project itself with ``--no-deps``, so a requirement missing from the lock would be missing from
the environment."""

from __future__ import annotations

import tomllib

import pytest
from helpers import REPO
from lockfile import LOCK, locked_requirements, pinned_version
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name


def pyproject_requirements() -> list[Requirement]:
    project = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    return [Requirement(line) for line in project["dependencies"] + project["optional-dependencies"]["test"]]


@pytest.mark.parametrize("requirement", pyproject_requirements(), ids=str)
def test_each_requirement_of_pyproject_is_locked_within_its_bounds(requirement):
    locked = locked_requirements(LOCK.read_text(encoding="utf-8"))
    name = canonicalize_name(requirement.name)
    assert name in locked, f"{requirement.name} is not in {LOCK.name}"
    version = pinned_version(locked[name])
    assert requirement.specifier.contains(version, prereleases=True), f"{LOCK.name} has {name}=={version}"


def test_the_lock_is_read_as_pinned_requirements():
    text = "# header\nzipp==4.1.2 ; python_full_version < '3.12' \\\n    --hash=sha256:ab \\\n    --hash=sha256:cd\n    # via importlib-metadata\nPyYAML==6.0.5 \\\n    --hash=sha256:ef\n"
    locked = locked_requirements(text)
    assert sorted(locked) == ["pyyaml", "zipp"]
    assert pinned_version(locked["zipp"]) == "4.1.2"
    assert str(locked["zipp"].marker) == 'python_full_version < "3.12"'
    with pytest.raises(ValueError, match="not pinned"):
        pinned_version(Requirement("numpy>=1.26"))
