"""The README and docs/: every file they point to is in the repository, the README stays short,
and they speak of the project, not of how it was worked on."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
DOCS = [README, *sorted((REPO / "docs").glob("*.md"))]
README_MAX_BYTES = 12_000
# repository paths quoted in the text: `conf/...`, `docs/...`, `bench/...`, `src/...`
QUOTED = re.compile(r"`((?:conf|docs|bench|src|tests)/[\w./-]+?)`")
# inline links and images, [text](target) and ![alt](target "title"); reference definitions
INLINE_LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]*)>?(?:\s+\"[^\"]*\")?\s*\)")
REFERENCE_LINK = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s|$)", re.MULTILINE)
FENCE = re.compile(r"^(```|~~~).*?^\1", re.MULTILINE | re.DOTALL)
EXTERNAL = re.compile(r"^(?:[a-z][a-z0-9+.-]*:|//)", re.IGNORECASE)  # http:, https:, mailto:
WORK_WORDING = re.compile(r"this session|previous session|the issue.s|session", re.IGNORECASE)


def _prose(doc: Path) -> str:
    """The document without its fenced code blocks (code is not a link)."""
    return FENCE.sub("", doc.read_text(encoding="utf-8"))


def relative_links(text: str) -> list[str]:
    """The relative link targets of a Markdown text, without their #anchors."""
    targets = INLINE_LINK.findall(text) + REFERENCE_LINK.findall(text)
    relative = []
    for target in targets:
        if not target or target.startswith("#") or EXTERNAL.match(target):
            continue
        relative.append(target.split("#", 1)[0])
    return relative


def test_link_parsing() -> None:
    text = (
        "[a](docs/x.md#part) ![b](docs/y.png) [c](https://example.org) [d](mailto:a@b.c)"
        ' [e](#top) [f](../z.md "title")\n[g]: docs/ref.md\n'
    )
    assert relative_links(text) == ["docs/x.md", "docs/y.png", "../z.md", "docs/ref.md"]


@pytest.mark.parametrize("doc", DOCS, ids=lambda doc: doc.relative_to(REPO).as_posix())
def test_relative_links_resolve(doc: Path) -> None:
    missing = [t for t in relative_links(_prose(doc)) if not (doc.parent / t).exists()]
    assert not missing, f"{doc.relative_to(REPO)}: links to missing files {missing}"


@pytest.mark.parametrize("doc", DOCS, ids=lambda doc: doc.relative_to(REPO).as_posix())
def test_quoted_paths_resolve(doc: Path) -> None:
    missing = []
    for path in QUOTED.findall(doc.read_text(encoding="utf-8")):
        if "<" in path or "*" in path:
            continue  # a pattern such as conf/world/<world>.yaml
        if not (REPO / path.rstrip("/.")).exists():
            missing.append(path)
    assert not missing, f"{doc.relative_to(REPO)}: quoted paths not in the repository {missing}"


def test_readme_is_short() -> None:
    size = len(README.read_bytes())
    assert size <= README_MAX_BYTES, f"README.md is {size} bytes (at most {README_MAX_BYTES})"


@pytest.mark.parametrize("doc", DOCS, ids=lambda doc: doc.relative_to(REPO).as_posix())
def test_docs_speak_of_the_project(doc: Path) -> None:
    text = doc.read_text(encoding="utf-8")
    found = sorted({m.group(0).lower() for m in WORK_WORDING.finditer(text)})
    assert not found, f"{doc.relative_to(REPO)}: {found}"


def test_the_design_document_the_help_names_is_there() -> None:
    from semdrive.cli import build_parser

    text = build_parser().format_help() + (build_parser().description or "")
    assert "docs/DESIGN.md" in text
    assert (REPO / "docs" / "DESIGN.md").is_file()
    assert (REPO / "data.dvc").is_file() and (REPO / "docs" / "drive360_source.md").is_file()
    assert (REPO / "LICENSE").is_file()
