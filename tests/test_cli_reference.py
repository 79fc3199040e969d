"""docs/cli.md is what tools/cli_reference.py makes of the parsers today: every command and every
option a user can type, with its help text and default. Regenerated in memory, no subprocess."""
from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

from egoloc.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]


def _tool():
    spec = importlib.util.spec_from_file_location("cli_reference", ROOT / "tools" / "cli_reference.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_committed_cli_reference_is_current():
    tool = _tool()
    assert (ROOT / "docs" / "cli.md").read_text() == tool.render(), (
        f"docs/cli.md is out of date with the parsers; regenerate it: {tool.COMMAND}")


def test_cli_reference_names_every_command_and_option():
    text = _tool().render()
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    missing = []
    for name, p in sub.choices.items():
        section = text.split(f"## `egoloc {name}`\n", 1)
        if len(section) < 2:
            missing.append(name)
            continue
        body = section[1].split("\n## ", 1)[0]
        for a in p._actions:
            if a.help == argparse.SUPPRESS or isinstance(a, argparse._HelpAction):
                continue
            names = a.option_strings or [a.metavar or a.dest]
            missing += [f"{name} {o}" for o in names if f"`{o}" not in body]
            if a.help and " ".join(a.help.split()[:3]).replace("|", "\\|") not in body:
                missing.append(f"{name} {names[0]}: help text")
    assert not missing, missing


def test_defaults_read_as_typed():
    tool = _tool()
    flag = argparse.ArgumentParser().add_argument("--x", action="store_true")
    on = argparse.ArgumentParser().add_argument("--r", action="store_true", default=True)
    size = argparse.ArgumentParser().add_argument("--size", default=(640, 480))
    unset = argparse.ArgumentParser().add_argument("--mode", default=None)
    need = argparse.ArgumentParser().add_argument("CLIP")
    assert [tool._default(a) for a in (flag, on, size, unset, need)] == ["off", "on", "`640x480`", "unset", "required"]
