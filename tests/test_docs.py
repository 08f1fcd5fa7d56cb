"""Every link in README.md and docs/ resolves inside the repository: a user clones the project alone."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")


@pytest.mark.parametrize("document", DOCUMENTS, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves_inside_the_repository(document: Path) -> None:
    broken = []
    for target in LINK.findall(document.read_text()):
        if re.match(r"[a-z]+://|mailto:|#", target):
            continue  # not a file of ours (no such link is expected; none may point outside)
        # "/x" is the repository's root (as GitHub renders it), anything else relative to the document
        file = target.split("#", 1)[0]
        path = (ROOT / file.lstrip("/") if file.startswith("/") else document.parent / file).resolve()
        if not path.exists() or ROOT not in (path, *path.parents):
            broken.append(target)
    assert broken == []


def test_nothing_links_to_an_outside_address() -> None:
    outside = [(d.name, t) for d in DOCUMENTS for t in LINK.findall(d.read_text()) if re.match(r"[a-z]+://", t)]
    assert outside == []


def test_the_architecture_tree_names_every_module() -> None:
    """docs/architecture.md's folder tree shows the architecture: a module left out of it is hidden."""
    text = (ROOT / "docs" / "architecture.md").read_text()
    tree = text.split("```", 2)[1]
    packages = ("protocols", "drivers", "links", "gateway", "sim_vehicle", "sim_usv")
    modules = [p for package in packages for p in sorted((ROOT / package).rglob("*.py"))
               if p.name not in ("__init__.py", "__main__.py")]
    missing = [str(p.relative_to(ROOT)) for p in modules if f" {p.name} " not in tree]
    assert missing == []
