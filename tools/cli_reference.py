"""Write docs/cli.md, the command-line reference, from the argparse parsers themselves, so that
every command and option is listed with its help text and default as the program has them:

    python tools/cli_reference.py > docs/cli.md

tests/test_cli_reference.py regenerates it in memory and fails when the committed file differs.
Help texts live in egoloc/commands/; change them there, then rerun this script."""
from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COMMAND = "python tools/cli_reference.py > docs/cli.md"


def _cell(text: str) -> str:
    """One table cell: one line, pipes escaped."""
    return " ".join(str(text).split()).replace("|", "\\|")


def _default(a: argparse.Action) -> str:
    """A flag is "off" unless it is what happens without it ("on"); a value is shown as typed;
    "unset" where the parser holds none (the meaning says what happens then)."""
    if a.nargs == 0:
        return "on" if a.default is True and isinstance(a, argparse._StoreTrueAction) else "off"
    if a.required or (not a.option_strings and a.nargs not in ("?", "*")):
        return "required"
    d = a.default
    if d is None or d is argparse.SUPPRESS or d == []:
        return "unset"
    if isinstance(d, tuple) and all(isinstance(x, int) for x in d):
        d = "x".join(map(str, d))          # image sizes: (640, 480) is typed 640x480
    elif isinstance(d, (list, tuple)):
        d = " ".join(map(str, d))
    return f"`{d}`"


def _rows(fmt: argparse.HelpFormatter, actions) -> list[str]:
    rows = []
    for a in actions:
        if a.help == argparse.SUPPRESS or isinstance(a, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        invocation = fmt._format_action_invocation(a)
        rows.append(f"| `{_cell(invocation)}` | {_default(a)} | {_cell(fmt._expand_help(a) if a.help else '')} |")
    return rows


def _usage(p: argparse.ArgumentParser) -> str:
    """A command's own short usage line; for `egoloc` itself one made here, not argparse's, whose
    layout differs between Python versions."""
    if p.usage:
        return " ".join(p.usage.replace("%(prog)s", p.prog).split())
    flags = [f"[{a.option_strings[-1]}]" for a in p._actions
             if a.option_strings and not isinstance(a, argparse._HelpAction)]
    return " ".join([p.prog, *flags, "COMMAND [options]"])


def _command(name: str, p: argparse.ArgumentParser) -> list[str]:
    fmt = p.formatter_class(prog=p.prog)
    out = [f"## `{p.prog}`", "", f"`{_usage(p)}`", ""]
    if p.description:
        out += [" ".join(p.description.split()), ""]
    for g in p._action_groups:
        rows = _rows(fmt, g._group_actions)
        if rows:
            head = "argument" if g.title == "positional arguments" else "option"
            out += [f"### {p.prog}: {g.title}", "", f"| {head} | default | meaning |", "|---|---|---|", *rows, ""]
    if p.epilog:
        out += [" ".join(p.epilog.split()), ""]
    return out


def render() -> str:
    """docs/cli.md as the parsers of this checkout define it."""
    sys.path.insert(0, str(ROOT))
    from egoloc.cli import build_parser

    top = build_parser()
    sub = next(a for a in top._actions if isinstance(a, argparse._SubParsersAction))
    helps = {c.dest: c.help for c in sub._choices_actions}
    fmt = top.formatter_class(prog=top.prog)
    out = ["# Command-line reference", "",
           f"Generated from the parsers by `{COMMAND}`; the help texts live in",
           "`egoloc/commands/`. `egoloc COMMAND --help` prints the same. The contract (exit status,",
           "streams, no abbreviated flags) is in [formats.md](formats.md#command-line); the options of",
           "each method and sampling (`--set KEY=VALUE`) are listed by `egoloc methods`.", "",
           "Defaults: `off` / `on` for a flag (whether it is in effect when not given), the value for an",
           "option, `required`, or `unset` where the parser holds no value and the meaning says what",
           "happens without the option.", "",
           f"`{_usage(top)}`", "", "| command | what it does |", "|---|---|"]
    out += [f"| [`{name}`](#egoloc-{name}) | {_cell(helps.get(name) or '')} |" for name in sub.choices]
    out += ["", "| option | default | meaning |", "|---|---|---|", *_rows(fmt, top._actions), ""]
    for name, p in sub.choices.items():
        out += _command(name, p)
    return re.sub(r"\n{3,}", "\n\n", "\n".join(out)).rstrip("\n") + "\n"


if __name__ == "__main__":
    sys.stdout.write(render())
