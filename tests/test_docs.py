"""The user's documents stay true to the code: links resolve, the README's commands parse, the
quick start runs what it says, and no development history leaks into product text."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from egoloc.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", ROOT / "BENCHMARKS.md", *sorted((ROOT / "docs").rglob("*.md"))]
FENCE = re.compile(r"```.*?```", re.S)


def _slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces -> hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _anchors(md: Path) -> set[str]:
    return {_slug(h) for h in re.findall(r"^#+ (.*)$", FENCE.sub("", md.read_text()), re.M)}


def test_readme_is_a_short_users_document():
    assert (ROOT / "README.md").stat().st_size <= 20_000


def test_docs_index_lists_every_page():
    index = (ROOT / "docs" / "README.md").read_text()
    linked = {(ROOT / "docs" / t.partition("#")[0]).resolve() for t in re.findall(r"\]\(([^)\s#]+)", index)}
    pages = {p.resolve() for p in (ROOT / "docs").rglob("*.md") if p.name != "README.md"}
    assert not pages - linked, f"pages missing from docs/README.md: {sorted(p.name for p in pages - linked)}"


def test_benchmarks_page_holds_current_figures_only():
    """BENCHMARKS.md: short, and every section dates its figures and names the CPU; the dated
    entries live in the archive, newest first."""
    page = ROOT / "BENCHMARKS.md"
    assert page.stat().st_size <= 30_000
    sections = re.split(r"^## ", FENCE.sub("", page.read_text()), flags=re.M)[1:]
    assert sections
    for sec in sections:
        title = sec.splitlines()[0]
        assert re.search(r"\b20\d\d-\d\d-\d\d\b", sec), f"BENCHMARKS.md: no date in '{title}'"
        assert re.search(r"AMD EPYC|Intel Xeon|Apple M|ARM|Graviton", sec), f"BENCHMARKS.md: no CPU in '{title}'"
    assert not re.search(r"^### 20\d\d-", page.read_text(), re.M), "dated entries belong in docs/benchmarks-archive.md"
    archive = FENCE.sub("", (ROOT / "docs" / "benchmarks-archive.md").read_text())
    dates = re.findall(r"^### (20\d\d-\d\d-\d\d) \([^)]*\): ", archive, re.M)
    assert len(dates) == len(re.findall(r"^### ", archive, re.M)), "every archive entry: '### DATE (CPU): title'"
    assert dates == sorted(dates, reverse=True), "archive entries go newest first"


@pytest.mark.parametrize("md", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(md):
    bad = []
    for target in re.findall(r"\]\(([^)\s]+)\)", FENCE.sub("", md.read_text())):
        if re.match(r"[a-z]+:", target):
            continue
        path, _, anchor = target.partition("#")
        dest = (md.parent / path).resolve() if path else md
        if not dest.exists():
            bad.append(target)
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            bad.append(target)
    assert not bad, f"{md.name}: broken links {bad}"


def _subcommands():
    p = build_parser()
    sub = next(a for a in p._actions if a.__class__.__name__ == "_SubParsersAction")
    return {name: {o for a in sp._actions for o in a.option_strings} for name, sp in sub.choices.items()}


def test_readme_commands_exist_with_their_options():
    cmds = _subcommands()
    lines = [ln.strip() for block in FENCE.findall((ROOT / "README.md").read_text())
             for ln in block.splitlines() if ln.strip().startswith("egoloc ")]
    assert len(lines) >= 10
    for ln in lines:
        words = ln.split("#", 1)[0].split()
        assert words[1] in cmds, ln
        unknown = [w.split("=")[0] for w in words[2:] if w.startswith("--") and w.split("=")[0] not in cmds[words[1]]]
        assert not unknown, f"{ln}: {unknown}"


def test_quick_start_is_what_ci_runs():
    make = (ROOT / "Makefile").read_text()
    recipe = re.search(r"^test:.*\n((?:\t.*\n)+)", make, re.M).group(1)
    assert recipe.index("ruff check") < recipe.index("pytest")
    assert "make test" in (ROOT / ".ci" / "run").read_text()
    readme = (ROOT / "README.md").read_text()
    assert "make demo" in readme and "make test" in readme
    assert re.search(r"^demo:", make, re.M)


HISTORY = re.compile(r"\b(session|work period|issue|ticket)[ #-]?\d|done[- ]when|\b(this|last|previous|next) session\b"
                     r"|\bcommit [0-9a-f]{7,40}\b", re.I)


def test_no_development_history_in_product_text():
    files = DOCS + sorted((ROOT / "egoloc").rglob("*.py")) + [ROOT / "Makefile", ROOT / "pyproject.toml"]
    hits = [f"{f.relative_to(ROOT)}:{i}: {ln.strip()}" for f in files
            for i, ln in enumerate(f.read_text().splitlines(), 1) if HISTORY.search(ln)]
    assert not hits, "\n".join(hits)
