"""The user docs point at files that exist: every dated note, figure and guide they name, and
every note listed in the notes' index (docs/notes/README.md).  Budget: well under a second."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# where a user or a maintainer reads a path: the guides, the README, the plug-ins' and the
# experiments' own notes, the code's docstrings
SOURCES = [ROOT / "README.md", *ROOT.glob("docs/**/*.md"), *ROOT.glob("tasks/**/*.md"), *ROOT.glob("devices/**/*.md"),
           *ROOT.glob("experiments/**/*.md"), *ROOT.glob("forcelfd/**/*.py"), *ROOT.glob("tasks/**/*.py"),
           *ROOT.glob("devices/**/*.py"), *ROOT.glob("experiments/**/*.py")]
NOTES = ROOT / "docs" / "notes"


def _mentions(pattern: str):
    for src in SOURCES:
        for m in re.finditer(pattern, src.read_text(encoding="utf-8")):
            yield src.relative_to(ROOT), m.group(1)


def test_every_named_note_and_guide_exists():
    missing = [(str(src), path) for src, path in _mentions(r"\b(docs/[A-Za-z0-9_./-]+\.md)\b")
               if not (ROOT / path).is_file()]
    assert not missing, missing


def test_every_figure_a_guide_shows_exists():
    missing = [(str(src), path) for src, path in _mentions(r"\]\((img/[A-Za-z0-9_.-]+)\)")
               if src.parts[0] == "docs" and not (ROOT / src.parent / path).is_file()]
    assert not missing, missing


def test_the_notes_index_lists_every_note_and_only_notes_that_exist():
    index = (NOTES / "README.md").read_text(encoding="utf-8")
    listed = set(re.findall(r"\]\(([A-Za-z0-9_.-]+\.md)\)", index))
    present = {p.name for p in NOTES.glob("*.md")} - {"README.md"}
    assert present - listed == set(), f"notes not in docs/notes/README.md: {sorted(present - listed)}"
    assert listed - present == set(), f"the index names notes that do not exist: {sorted(listed - present)}"
