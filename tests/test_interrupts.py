"""A Ctrl-C that lands inside a finalizer (a weakref callback, __del__, the garbage collector) is
not printed as a traceback and lost: it is sent again, to take effect in ordinary code."""
from __future__ import annotations

import gc
import signal
import sys
import weakref

import pytest

from egoloc import interrupts
from egoloc.errors import Interrupted


def test_an_interrupt_raised_in_a_finalizer_is_sent_again_not_printed(monkeypatch):
    sent, other = [], []
    monkeypatch.setattr(interrupts, "again_later", sent.append)
    monkeypatch.setattr(sys, "unraisablehook", interrupts.resend_lost(other.append))

    class Held:
        pass

    def callback(_ref):
        raise Interrupted(signal.SIGINT)          # what raise_interrupted does mid-finalizer

    h = Held()
    ref = weakref.ref(h, callback)
    del h
    gc.collect()
    assert ref() is None
    assert sent == [signal.SIGINT] and other == []


def test_other_unraisable_exceptions_go_to_the_hook_before(monkeypatch):
    sent, other = [], []
    monkeypatch.setattr(interrupts, "again_later", sent.append)
    monkeypatch.setattr(sys, "unraisablehook", interrupts.resend_lost(other.append))

    class Bad:
        def __del__(self):
            raise ValueError("not a signal")

    b = Bad()
    del b
    gc.collect()
    assert sent == [] and len(other) == 1 and isinstance(other[0].exc_value, ValueError)


def test_the_command_line_restores_the_hook(tmp_path):
    from egoloc.cli import main

    before = sys.unraisablehook
    with pytest.raises(SystemExit):
        main(["--help"])
    assert main(["methods"]) == 0
    assert sys.unraisablehook is before
