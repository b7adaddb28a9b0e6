"""Write one benchmark's section of docs/BENCHMARKS.md, leaving the other sections as they are."""

from __future__ import annotations

from pathlib import Path

DOC = Path(__file__).resolve().parents[1] / "docs" / "BENCHMARKS.md"


def replace_section(heading: str, text: str, doc_path: Path = DOC) -> None:
    """Replace the section whose heading line starts with ``heading`` (e.g. ``"## Model "``) by ``text``;
    append ``text`` when there is no such section."""
    doc = doc_path.read_text() if doc_path.exists() else "# Benchmarks\n"
    start = doc.find("\n" + heading)
    if start < 0:
        doc = doc.rstrip("\n") + "\n\n" + text
    else:
        end = doc.find("\n## ", start + 1)
        doc = doc[:start + 1] + text + (doc[end:] if end >= 0 else "")
    doc_path.write_text(doc)
