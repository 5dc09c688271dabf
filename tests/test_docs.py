"""The user docs hold together: links resolve, the README stays short, no lab notebook.

README.md is a user's page (at most 300 lines) and docs/*.md are pages by audience. Every
relative link in them must reach a file of the checkout, and an anchor (``page.md#part``)
a heading of that page. The user docs (all but docs/DESIGN.md, whose departures from the
paper may say where they come from) hold no commit hashes and no issue numbers: history
is ``git log`` and CHANGELOG.md.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
PAGES = sorted((ROOT / "docs").glob("*.md"))
DOCS = [README, *PAGES]
USER_DOCS = [p for p in DOCS if p.name != "DESIGN.md"]
MAX_README_LINES = 300

PENDING_PAGES = frozenset(
    {"docs/anytime.md", "docs/robustness.md", "docs/general-pushing.md", "docs/trajectory.md"}
)
"""Pages that feature branches write while this one is open (the anytime planner, the
uncertainty box and Monte-Carlo replay, the general pushing model, trajectory export).
The README and docs/cli.md link to them already; until they are merged a link to one of
them is not checked while the file is missing. Delete this set once they are on main."""

FENCE = re.compile(r"^(```|~~~)")
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
CODE_SPAN = re.compile(r"`[^`]*`")
HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")
ISSUE = re.compile(r"\bissues?\s*#?\d+", re.IGNORECASE)
# A commit hash, abbreviated (7 to 12 hex digits) or whole (40): letters and digits both.
HASH = re.compile(r"(?<![\w.-])(?=[0-9a-f]*[a-f])(?=[0-9a-f]*\d)([0-9a-f]{7,40})(?![\w-])")
# prepush's own ids in real outputs are not commits: jobs and batches are 16 hex digits,
# an event's id is its stream's 12 digits and its number (``83d05a7b560d.1``).
JOB_ID = re.compile(r"[0-9a-f]{16}")


def prose_lines(path: Path) -> list[tuple[int, str, bool]]:
    """(line number, text, inside a fenced code block) for every line of ``path``."""
    out, fenced = [], False
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if FENCE.match(line.strip()):
            fenced = not fenced
            out.append((n, line, True))
            continue
        out.append((n, line, fenced))
    return out


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = heading.replace("`", "").strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for _, line, fenced in prose_lines(path):
        m = None if fenced else HEADING.match(line)
        if m:
            base = slug(m.group(2))
            k = seen.get(base, 0)
            seen[base] = k + 1
            out.add(base if k == 0 else f"{base}-{k}")
    return out


def links(path: Path) -> list[tuple[int, str]]:
    """The link targets outside code blocks and code spans."""
    out = []
    for n, line, fenced in prose_lines(path):
        if not fenced:
            out += [(n, m.group(1)) for m in LINK.finditer(CODE_SPAN.sub("", line))]
    return out


def rel(path: Path) -> str:
    return path.relative_to(ROOT).as_posix() if path.is_relative_to(ROOT) else path.name


def broken_links(path: Path) -> list[str]:
    bad = []
    for n, target in links(path):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
            continue
        file_part, _, anchor = target.partition("#")
        dest = (path.parent / file_part).resolve() if file_part else path
        where = f"{rel(path)}:{n}: {target}"
        if not dest.is_relative_to(ROOT):
            bad.append(f"{where} (outside the checkout)")
            continue
        if not dest.exists():
            if rel(dest) not in PENDING_PAGES:
                bad.append(f"{where} (no such file)")
            continue
        if anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            bad.append(f"{where} (no heading with that anchor in {rel(dest)})")
    return bad


@pytest.mark.parametrize("path", DOCS, ids=rel)
def test_every_relative_link_resolves(path: Path) -> None:
    assert broken_links(path) == []


def test_the_link_check_finds_a_broken_link(tmp_path: Path) -> None:
    page = tmp_path / "page.md"
    page.write_text(
        "# Title\n\nSee [this](missing.md), [that](#title), [gone](#nowhere) and "
        "`[code](not-a-link.md)`.\n\n```\n[in a block](also-not.md)\n```\n"
    )
    assert [t for _, t in links(page)] == ["missing.md", "#title", "#nowhere"]
    assert anchors(page) == {"title"}
    assert slug("5. The replay (`prepush verify`, `planner/replay/`)") == (
        "5-the-replay-prepush-verify-plannerreplay"
    )


def test_readme_is_a_short_page() -> None:
    lines = README.read_text(encoding="utf-8").count("\n")
    assert lines <= MAX_README_LINES, f"README.md has {lines} lines"


def history_in(path: Path) -> list[str]:
    found = []
    for n, line, _ in prose_lines(path):
        for m in ISSUE.finditer(line):
            found.append(f"{rel(path)}:{n}: {m.group(0)!r}")
        for m in HASH.finditer(line):
            token, after = m.group(1), line[m.end() : m.end() + 2]
            if JOB_ID.fullmatch(token) or (len(token) == 12 and re.match(r"\.\d", after)):
                continue
            found.append(f"{rel(path)}:{n}: {token!r}")
    return found


@pytest.mark.parametrize("path", USER_DOCS, ids=rel)
def test_user_docs_hold_no_commit_hashes_or_issue_numbers(path: Path) -> None:
    assert history_in(path) == []


def test_the_history_check_finds_hashes_and_issues(tmp_path: Path) -> None:
    page = tmp_path / "page.md"
    page.write_text(
        "Fixed in issue 14 (5d6bb92), see Issue #9 and git archive "
        "af33e54f0c3a1b2d4e5f60718293a4b5c6d7e8f9.\n"
        "Not these: 1048576 bytes, job b4c37f5c76747f69, event 83d05a7b560d.1, deadbeef.\n"
    )
    assert [f.split(": ", 1)[1] for f in history_in(page)] == [
        "'issue 14'",
        "'Issue #9'",
        "'5d6bb92'",
        "'af33e54f0c3a1b2d4e5f60718293a4b5c6d7e8f9'",
    ]
