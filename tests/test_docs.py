"""The user's documentation (README.md and docs/*.md) stands alone: it is short enough at the top, names no commits,
issues or files outside the repository, and every relative link and image it has resolves.

Each check is a small helper tested on a bad string as well, so that a check that can never fail would show here.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
README_MAX_LINES = 250
MIN_PAGES = 5


def pages() -> list[Path]:
    return [README, *sorted(DOCS.glob("*.md"))]


# ---- what the documentation must not say ----

BACKTICKED_HEX = re.compile(r"`([0-9a-f]{7,40})`")
COMMIT_WORD_HEX = re.compile(r"\bcommits?\b\W{0,3}([0-9a-f]{7,40})\b", re.IGNORECASE)
BARE_HEX = re.compile(r"(?<![\w/.-])([0-9a-f]{7,40})(?![\w/.-])")
ISSUE_NUMBER = re.compile(r"\b(?:issues?|PR|pull request)\s*#?\s*\d+", re.IGNORECASE)
FORBIDDEN = ("../shared", "SPEC.md", "STYLE.md", "/work/")


def commit_hashes(text: str) -> list[str]:
    """Words that look like commit hashes: a backticked hex string of 7-40 digits, a hex string after "commit", or a
    bare hex word of 7-40 characters with both a digit and a letter (e.g. 8255f49)."""
    found = BACKTICKED_HEX.findall(text) + COMMIT_WORD_HEX.findall(text)
    found += [w for w in BARE_HEX.findall(text) if re.search(r"\d", w) and re.search(r"[a-f]", w)]
    return list(dict.fromkeys(found))


def issue_references(text: str) -> list[str]:
    return ISSUE_NUMBER.findall(text)


def forbidden_strings(text: str) -> list[str]:
    return [s for s in FORBIDDEN if s in text]


def test_the_checks_catch_bad_text():
    assert commit_hashes("at `8255f49` it was") == ["8255f49"]
    assert commit_hashes("remade at 8255f49, faster") == ["8255f49"]
    assert commit_hashes("since commit 64e5ca8") != []
    assert commit_hashes("the commit `2619bfc`/`5c9824b`") != []
    assert commit_hashes("a 5x5x4 library, 1,024 cars, 0.25 m, 1e-9 m, options-5x5x4-<hash>.safetensors") == []
    assert issue_references("issue 10 asks for 2 M car-steps/s") == ["issue 10"]
    assert issue_references("see issues #12") != []
    assert issue_references("no issue here, 12 tracks") == []
    assert forbidden_strings("the contract is `../shared/SPEC.md`") == ["../shared", "SPEC.md"]
    assert forbidden_strings("see STYLE.md") == ["STYLE.md"]
    assert forbidden_strings("read /work/PLAN.md") == ["/work/"]
    assert forbidden_strings("see docs/task.md") == []


@pytest.mark.parametrize("page", pages(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_a_page_names_no_commit_issue_or_outside_file(page):
    text = page.read_text(encoding="utf-8")
    assert commit_hashes(text) == [], f"{page.name}: commit hashes {commit_hashes(text)}"
    assert issue_references(text) == [], f"{page.name}: issue references {issue_references(text)}"
    assert forbidden_strings(text) == [], f"{page.name}: mentions {forbidden_strings(text)}"


def test_readme_is_short_and_docs_has_pages():
    assert len(README.read_text(encoding="utf-8").splitlines()) <= README_MAX_LINES
    assert len(list(DOCS.glob("*.md"))) >= MIN_PAGES


def test_readme_python_example_sits_under_its_heading():
    text = README.read_text(encoding="utf-8")
    first = text.index("```python")
    headings = re.findall(r"^## .*$", text[:first], flags=re.MULTILINE)
    assert headings and headings[-1].strip() == "## Python"


# ---- links ----

LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
IMG = re.compile(r"<img\s[^>]*src=\"([^\"]+)\"", re.IGNORECASE)
FENCE = re.compile(r"^(```|~~~).*?^\1", re.MULTILINE | re.DOTALL)
INLINE_CODE = re.compile(r"`[^`\n]*`")


def prose(text: str) -> str:
    """The text without fenced code blocks and inline code (links there are not links)."""
    return INLINE_CODE.sub("", FENCE.sub("", text))


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped (but - and _), spaces to hyphens."""
    text = re.sub(r"`|\*\*|__", "", heading.strip().lower())
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(text: str) -> set[str]:
    """Every heading anchor of a markdown text (duplicates numbered -1, -2, ... as GitHub does)."""
    seen: dict[str, int] = {}
    out = set()
    for line in FENCE.sub("", text).splitlines():
        m = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not m:
            continue
        base = slug(m.group(1))
        n = seen.get(base, 0)
        out.add(base if n == 0 else f"{base}-{n}")
        seen[base] = n + 1
    return out


def broken_links(text: str, here: Path) -> list[str]:
    """The relative links and images of ``text`` (a file in the directory ``here``) that do not resolve: a missing
    file, or an anchor that is no heading of the markdown file it points into."""
    bad = []
    body = prose(text)
    for target in LINK.findall(body) + IMG.findall(body):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.IGNORECASE):  # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        file = (here / path).resolve() if path else None
        if file is not None and not file.exists():
            bad.append(target)
            continue
        if anchor:
            source = file.read_text(encoding="utf-8") if file is not None else text
            if (file is None or file.suffix == ".md") and anchor not in anchors(source):
                bad.append(target)
    return bad


def test_the_link_check_catches_bad_links():
    assert slug("Choices the task leaves open") == "choices-the-task-leaves-open"
    assert slug("`ta-torch` and its *config*: groups (1-2)") == "ta-torch-and-its-config-groups-1-2"
    text = "# Top\n## Top\n```\n# not a heading\n```\n"
    assert anchors(text) == {"top", "top-1"}
    assert broken_links("[a](missing.md) ![b](nothing.png)", DOCS) == ["missing.md", "nothing.png"]
    assert broken_links('<img src="docs/none.png" width="5%">', ROOT) == ["docs/none.png"]
    assert broken_links("[a](task.md#no-such-heading)", DOCS) == ["task.md#no-such-heading"]
    assert broken_links("# Here\n[a](#here) [b](#there)", DOCS) == ["#there"]
    assert broken_links("[a](https://example.org/x.md) `[c](nowhere.md)`", DOCS) == []
    assert broken_links("```\n[c](nowhere.md)\n```", DOCS) == []


@pytest.mark.parametrize("page", pages(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_relative_link_resolves(page):
    assert broken_links(page.read_text(encoding="utf-8"), page.parent) == []
