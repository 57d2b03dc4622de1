"""The README and docs/ link only inside the repository, and every such link resolves: a clone
has no ../shared, and a page renamed leaves no link behind."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from helpers import REPO

PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")  # [text](target)
ANCHOR_CHARS = re.compile(r"[^\w\- ]")


def _anchors(page: Path) -> set[str]:
    """GitHub's heading anchors: lower case, spaces to hyphens, punctuation dropped."""
    heads = re.findall(r"^#+ (.+)$", page.read_text(encoding="utf-8"), re.M)
    return {ANCHOR_CHARS.sub("", h.strip().lower()).replace(" ", "-") for h in heads}


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_every_relative_link_resolves_inside_the_repository(page):
    bad = []
    for target in LINK.findall(page.read_text(encoding="utf-8")):
        if re.match(r"[a-z]+:", target):  # https:, mailto: …
            continue
        path, _, anchor = target.partition("#")
        where = (page.parent / path).resolve() if path else page
        missing = not where.is_relative_to(REPO) or not where.exists()
        if missing or (anchor and where.suffix == ".md" and anchor not in _anchors(where)):
            bad.append(target)
    assert bad == [], f"{page.name}: {bad}"
