"""A method's provenance and config hash hold that method's and its sampling's options only: a
new option of one method (or sampling) leaves every other method's records and resumable
batches as they were."""
from __future__ import annotations

import dataclasses

import pytest

from egoloc.localize import LocateConfig
from egoloc.localize.methods import METHODS, SAMPLINGS
from egoloc.registry import opt


def _task(cfg, clip):
    from egoloc.runner import ClipTask

    return ClipTask(clip_path=str(clip), name="c", out_dir=str(clip.parent / "out"), cfg=cfg, run_id="r")


def _combos() -> list[LocateConfig]:
    """Every method, each sampled one with every sampling."""
    out = []
    for m in METHODS.entries():
        for s in (SAMPLINGS.names() if m.sampled else [None]):
            out.append(LocateConfig(method=m.name, vlm="sim", **({"sampling": s} if s else {})))
    return out


def _records(tmp_path) -> dict:
    from egoloc.runner import config_hash

    clip = tmp_path / "clip.mp4"
    clip.write_bytes(b"x" * 10)
    return {(c.method, c.sampling if c.entry.sampled else None): (c.to_dict(), config_hash(_task(c, clip)))
            for c in _combos()}


@pytest.fixture
def swap():
    """Replace a registry entry's config by a subclass with one more option; undone after."""
    undo = []

    def do(registry, name):
        old = registry.get(name)
        cls = dataclasses.make_dataclass(f"{old.config.__name__}Plus",
                                         [("throwaway_option", int, opt(7, "a test's option"))], bases=(old.config,))
        registry.register(dataclasses.replace(old, config=cls), replace=True)
        undo.append((registry, old))

    yield do
    for registry, old in undo:
        registry.register(old, replace=True)


@pytest.mark.parametrize("registry,name", [(METHODS, "greedy"), (METHODS, "tpivot"), (SAMPLINGS, "paper"),
                                           (SAMPLINGS, "fast")])
def test_an_option_of_one_entry_leaves_every_other_hash(tmp_path, swap, registry, name):
    before = _records(tmp_path)
    swap(registry, name)
    after = _records(tmp_path)
    assert before.keys() == after.keys()
    changed = {k for k in before if before[k] != after[k]}
    if registry is METHODS:
        owners = {k for k in before if k[0] == name}
    else:
        owners = {k for k in before if k[1] == name}
    assert changed == owners and owners          # the entry's own records change, no other's
    for k in owners:
        assert after[k][0]["throwaway_option"] == 7 and "throwaway_option" not in before[k][0]


def test_a_record_holds_its_own_options_only():
    tp = LocateConfig(method="tpivot").to_dict()
    assert "tpivot_iterations" in tp and "n_key" not in tp and "sampling" not in tp
    assert "fast_calls_per_event" not in tp and "greedy_max_tiles" not in tp
    eg = LocateConfig(method="egoloc", sampling="paper").to_dict()
    assert eg["sampling"] == "paper" and "n_key" in eg and "fast_calls_per_event" not in eg
    assert "tpivot_iterations" not in eg
