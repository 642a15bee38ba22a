"""The documentation site's structure, checked without Sphinx (``make docs`` builds it).

Sphinx is in the ``docs`` extra, not the test extra, so ``make test`` checks here what a
page can break on its own: every page is in a table of contents, every relative link and
image points at a file that exists. ``make docs``
checks the rest (anchors, docstring cross-references) with warnings as errors.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PAGES = sorted(DOCS.glob("*.md"))
# [text](target) and ![alt](target), the target up to a space, ")" or "#"
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s#]*)(#[^)\s]*)?\)")
TOCTREE = re.compile(r"```\{toctree\}\n(.*?)```", re.S)


def _toctree_entries(page: Path) -> set[str]:
    """The documents a page's toctree directives list (options skipped)."""
    entries = set()
    for block in TOCTREE.findall(page.read_text(encoding="utf-8")):
        for line in block.splitlines():
            line = line.strip()
            if line and not line.startswith(":"):
                entries.add(line)
    return entries


def _outside_code(text: str) -> str:
    """``text`` without its fenced code blocks (links shown as code are no links)."""
    return re.sub(r"^```[^\n]*\n.*?^```", "", text, flags=re.S | re.M)


def test_every_page_is_in_a_table_of_contents():
    listed = set()
    for page in PAGES:
        listed |= _toctree_entries(page)
    orphans = [p.stem for p in PAGES if p.stem != "index" and p.stem not in listed]
    assert not orphans, (
        f"pages in no toctree (add them to docs/index.md or user-guide.md): {orphans}"
    )
    missing = sorted(e for e in listed if not (DOCS / f"{e}.md").exists() and e != "api/index")
    assert not missing, f"toctree entries with no page: {missing}"


@pytest.mark.parametrize("page", [*PAGES, ROOT / "README.md"], ids=lambda p: p.name)
def test_relative_links_and_images_exist(page):
    text = _outside_code(page.read_text(encoding="utf-8"))
    broken = []
    for target, _anchor in LINK.findall(text):
        if not target or re.match(r"[a-z]+:", target):  # same page, or http:, mailto:
            continue
        if target.startswith("api/"):  # generated at build time by docs/conf.py
            continue
        if not (page.parent / target).exists():
            broken.append(target)
    assert not broken, f"{page.name}: links to files that do not exist: {broken}"
