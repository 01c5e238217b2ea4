"""The project's docs carry every fact it relies on (issue 14, item 16): nothing a user
reads points outside the repository, and no fact is cited from a file a user never gets."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TEXTS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")),
         *sorted((ROOT / "runtime" / "templates").glob("*.j2"))]


def test_no_link_or_path_outside_the_repository():
    for path in TEXTS:
        text = path.read_text()
        assert "../shared" not in text and "shared/paper" not in text and "shared/spec" not in text, path
        for target in re.findall(r"\]\(([^)]+)\)", text):  # markdown links
            if "://" in target or target.startswith("#") or "{{" in target:
                continue
            assert (path.parent / target.split("#")[0]).resolve().is_relative_to(ROOT), (path, target)


def test_no_fact_is_cited_from_the_papers_notes():
    sources = TEXTS + sorted((ROOT / "runtime").rglob("*.py")) + sorted((ROOT / "derive").rglob("*.py"))
    for path in sources:
        assert not re.search(r"NOTES\.md fact", path.read_text()), path


def test_the_docs_it_points_to_exist():
    for name in ("interface.md", "modelling.md", "fixed_points.md"):
        assert (ROOT / "docs" / name).is_file()
