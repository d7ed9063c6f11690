"""Every file the README, the docs and `semdrive --help` point to is in the repository."""

from __future__ import annotations

import re
from pathlib import Path

from semdrive.cli import build_parser

REPO = Path(__file__).resolve().parents[1]
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
# repository paths quoted in the text: `conf/...`, `docs/...`, `bench/...`, `src/...`
QUOTED = re.compile(r"`((?:conf|docs|bench|src|tests)/[\w./-]+?)`")
LINK = re.compile(r"\]\(((?!https?:)[^)#\s]+)\)")


def test_markdown_links_and_quoted_paths_resolve() -> None:
    missing = []
    for doc in DOCS:
        text = doc.read_text(encoding="utf-8")
        for target in LINK.findall(text):
            if not (doc.parent / target).exists():
                missing.append(f"{doc.name}: link {target}")
        for path in QUOTED.findall(text):
            if "<" in path or "*" in path:
                continue  # a pattern such as conf/world/<world>.yaml
            if not (REPO / path.rstrip("/.")).exists():
                missing.append(f"{doc.name}: {path}")
    assert not missing, missing


def test_the_design_document_the_help_names_is_there() -> None:
    text = build_parser().format_help() + (build_parser().description or "")
    assert "docs/DESIGN.md" in text
    assert (REPO / "docs" / "DESIGN.md").is_file()
    assert (REPO / "data.dvc").is_file() and (REPO / "docs" / "drive360_source.md").is_file()
