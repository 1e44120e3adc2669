"""The docs say what is, not how we got there: no diary, figures with their command and commit,
links that resolve, and a README that reads in ten minutes."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DOCS = [
    ROOT / "README.md",
    ROOT / "CONTRIBUTING.md",
    ROOT / "deploy" / "README.md",
    *sorted((ROOT / "docs").glob("*.md")),
]
# a storyline of issues, days or sessions (a Zenoh session is a session, not a day of work)
DIARY = re.compile(
    r"\bthis session\b|\b(?:first|second|third|last|next) (?:session|day)\b|\bsession's start\b"
    r"|\bissue \d+\b|\bbefore this (?:session|change)\b|\bthe same day\b",
    re.IGNORECASE,
)
COMMIT = re.compile(r"\b[0-9a-f]{7,40}\b")
COMMAND = re.compile(r"`(?:sudo )?(?:python bench/|hanes )[^`]*`")


def test_no_doc_narrates_issues_days_or_sessions():
    found = [
        f"{p.relative_to(ROOT)}:{n}: {m.group(0)!r}"
        for p in DOCS
        for n, line in enumerate(p.read_text().splitlines(), 1)
        for m in DIARY.finditer(line)
    ]
    assert not found, "\n".join(found)


def test_the_readme_stays_short():
    assert (ROOT / "README.md").stat().st_size <= 14_400  # 60 % of the 24 KB it once was


def _performance_parts() -> dict[str, str]:
    """runtime.md's Performance section: each ``###`` subsection's title and text."""
    text = (ROOT / "docs" / "runtime.md").read_text()
    section = text[text.index("## Performance (measured)") :]
    parts = re.split(r"^### (.+)$", section, flags=re.MULTILINE)
    return dict(zip(parts[1::2], parts[2::2], strict=True))


def test_every_performance_figure_names_its_command_and_commit():
    parts = _performance_parts()
    assert len(parts) >= 6
    for title, text in parts.items():
        above = ""  # a table's command and commit are in the paragraph above it
        for para in re.split(r"\n\s*\n", text.strip()):
            said = above + para if para.startswith("|") else para
            if re.search(r"\d", para) and ("steps/s" in para or " s" in para or "%" in para):
                assert COMMAND.search(said), f"{title}: a figure without its command:\n{para[:300]}"
                assert COMMIT.search(said), f"{title}: a figure without its commit:\n{para[:300]}"
            if not para.startswith("|"):
                above = para


def test_relative_links_resolve():
    link = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")
    broken = [
        f"{p.relative_to(ROOT)}: {target}"
        for p in DOCS
        for target in link.findall(p.read_text())
        if not target.startswith(("http://", "https://", "mailto:")) and not (p.parent / target).exists()
    ]
    assert not broken, "\n".join(broken)
