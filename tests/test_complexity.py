"""The orchestration stays readable: no function of egoloc/pipeline/, egoloc/runner/ or
egoloc/commands/ has a cyclomatic complexity over MAX_COMPLEXITY or more than MAX_LINES lines
(radon, the test extra). The localize strategies' search kernels live elsewhere and are exempt."""
from __future__ import annotations

from pathlib import Path

import pytest

radon = pytest.importorskip("radon.complexity")

PKG = Path(__file__).resolve().parents[1] / "egoloc"
CHECKED = ("pipeline", "runner", "commands")
MAX_COMPLEXITY = 25
MAX_LINES = 80


def blocks(source: str):
    """Every function, method and nested function of a module, as radon sees it."""
    todo = list(radon.cc_visit(source))
    while todo:
        b = todo.pop()
        todo.extend(getattr(b, "closures", []) or [])
        todo.extend(getattr(b, "methods", []) or [])
        if not hasattr(b, "methods"):        # a class's own complexity is its methods'
            yield b


def offenders(root: Path = PKG, packages=CHECKED) -> list[str]:
    out = []
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            for b in blocks(path.read_text(encoding="utf-8")):
                lines = b.endline - b.lineno + 1
                if b.complexity > MAX_COMPLEXITY or lines > MAX_LINES:
                    out.append(f"{path.relative_to(root)}:{b.lineno} {b.fullname}: complexity {b.complexity}, "
                               f"{lines} lines")
    return out


def test_the_check_finds_a_long_complex_function(tmp_path):
    (tmp_path / "pipeline").mkdir()
    branches = "".join(f"    if x == {i}:\n        return {i}\n" for i in range(30))
    (tmp_path / "pipeline" / "m.py").write_text(f"def ok(x):\n    return x\n\n\ndef bad(x):\n{branches}    return -1\n")
    found = offenders(tmp_path, ("pipeline",))
    assert len(found) == 1 and "bad: complexity 31, 62 lines" in found[0]


def test_no_function_of_the_orchestration_is_too_long_or_too_complex():
    found = offenders()
    assert not found, "split these: " + "; ".join(found)
