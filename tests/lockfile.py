"""requirements.lock read back: each locked package's requirement, by name. Tests only."""

from __future__ import annotations

import re

from helpers import REPO
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

LOCK = REPO / "requirements.lock"


def locked_requirements(text: str) -> dict[str, Requirement]:
    """A requirements file as uv pip compile writes it (``name==version ; marker`` with its
    ``--hash`` options on continuation lines and ``#`` comments), keyed by canonical name."""
    requirements = {}
    for line in text.replace("\\\n", " ").splitlines():
        line = re.sub(r"--hash=\S+", "", line.split("#", 1)[0]).strip()
        if line:
            requirement = Requirement(line)
            requirements[canonicalize_name(requirement.name)] = requirement
    return requirements


def pinned_version(requirement: Requirement) -> str:
    """The one version a locked requirement allows."""
    (specifier,) = requirement.specifier
    if specifier.operator != "==":
        raise ValueError(f"{requirement} is not pinned to one version")
    return specifier.version
