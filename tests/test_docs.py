"""The documentation's links hold: every relative link and image path in ``README.md`` and ``docs/**/*.md``
resolves to a file or folder of the repository, every figure under ``docs/`` is shown or linked by some page, a
figure a page shows sits beside it (in the page's folder or below), and the README stays at most
``README_MAX_BYTES``. Web links (``http(s)://``, ``mailto:``) and pure ``#anchor`` links are not checked; a
``#anchor`` is stripped from a path."""

from __future__ import annotations

import re
from pathlib import Path
from urllib.parse import unquote

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").rglob("*.md"))]
README_MAX_BYTES = 15_000
FIGURE_SUFFIXES = {".png", ".jpg", ".jpeg", ".gif", ".svg"}

FENCE = re.compile(r"^ {0,3}(```|~~~).*?^ {0,3}\1[^\n]*$", re.MULTILINE | re.DOTALL)
CODE_SPAN = re.compile(r"(`+)(?!`).*?(?<!`)\1(?!`)", re.DOTALL)
# [text](target "title") and ![alt](target); the text may hold one level of brackets and span lines.
INLINE = re.compile(r"(!?)\[(?:[^\[\]]|\[[^\[\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+[\"'(][^)]*)?\)")
REFERENCE = re.compile(r"^ {0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+.*)?$", re.MULTILINE)
HTML = re.compile(r"<(img|a)\b[^>]*?\b(?:src|href)\s*=\s*[\"']([^\"']+)[\"']", re.IGNORECASE)
EXTERNAL = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*:")  # http:, https:, mailto:, ...


def _prose(text: str) -> str:
    """``text`` without fenced code blocks and code spans, where brackets and parentheses are code, not links."""
    return CODE_SPAN.sub("", FENCE.sub("", text))


def links(page: Path) -> list[tuple[str, bool]]:
    """``(target, is_image)`` of every link and image in ``page``, in order."""
    text = _prose(page.read_text(encoding="utf-8"))
    found = [(m.group(2), m.group(1) == "!") for m in INLINE.finditer(text)]
    found += [(m.group(1), False) for m in REFERENCE.finditer(text)]
    found += [(m.group(2), m.group(1).lower() == "img") for m in HTML.finditer(text)]
    return found


def resolve(page: Path, target: str) -> Path | None:
    """The file ``target`` names from ``page``, or ``None`` for a web link or a pure anchor."""
    if EXTERNAL.match(target) or target.startswith("#"):
        return None
    path = unquote(target.split("#", 1)[0].split("?", 1)[0])
    base = ROOT if path.startswith("/") else page.parent
    return (base / path.lstrip("/")).resolve()


def _name(page: Path) -> str:
    return page.relative_to(ROOT).as_posix()


@pytest.mark.parametrize("page", PAGES, ids=_name)
def test_every_relative_link_resolves(page):
    broken = [target for target, _ in links(page) if (path := resolve(page, target)) and not path.exists()]
    assert not broken, f"{_name(page)} links to missing paths: {broken}"


@pytest.mark.parametrize("page", PAGES, ids=_name)
def test_shown_figures_sit_beside_their_page(page):
    folder = page.parent.resolve()
    elsewhere = [target for target, image in links(page)
                 if image and (path := resolve(page, target)) and not path.is_relative_to(folder)]  # fmt: skip
    assert not elsewhere, f"{_name(page)} shows figures outside its folder: {elsewhere}"


def test_every_figure_in_docs_is_shown_or_linked():
    referenced = {path for page in PAGES for target, _ in links(page) if (path := resolve(page, target))}
    figures = [p.resolve() for p in (ROOT / "docs").rglob("*") if p.suffix.lower() in FIGURE_SUFFIXES]
    orphans = sorted(p.relative_to(ROOT).as_posix() for p in figures if p not in referenced)
    assert not orphans, f"figures no page shows or links: {orphans}"


def test_readme_stays_short():
    size = README.stat().st_size
    assert size <= README_MAX_BYTES, f"README.md is {size:,} bytes, more than {README_MAX_BYTES:,}"


def test_the_link_parser_sees_links_and_skips_code(tmp_path):
    page = tmp_path / "page.md"
    page.write_text(
        "See [a](a.md#x), ![b](fig/b.png 'title') and [two\nlines](c/).\n"
        '`[not](code.md)` <img src="d.png"> [e]: e.md\n[ref]: f.md\n'
        "```python\nrewards['room'](state)\n```\n[web](https://example.org) [top](#top)\n",
        encoding="utf-8",
    )
    assert links(page) == [("a.md#x", False), ("fig/b.png", True), ("c/", False), ("https://example.org", False),
                           ("#top", False), ("f.md", False), ("d.png", True)]  # fmt: skip
    assert resolve(page, "#top") is None and resolve(page, "https://example.org") is None
    assert resolve(page, "a.md#x") == (tmp_path / "a.md").resolve()
