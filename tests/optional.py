"""Skip marks for tests that need an optional package, decided without importing it: torch and
transformers alone take seconds to import, which a module-level importorskip spends at collection
even when only other tests run."""
from __future__ import annotations

import importlib.util

import pytest


def requires(*modules: str, hint: str = "") -> pytest.MarkDecorator:
    missing = [m for m in modules if importlib.util.find_spec(m.split(".")[0]) is None]
    reason = f"needs {', '.join(missing)}" + (f" ({hint})" if hint else "")
    return pytest.mark.skipif(bool(missing), reason=reason)
