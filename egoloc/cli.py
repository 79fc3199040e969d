"""The `egoloc` command line: a thin layer that parses arguments and calls the Python API.

Each subcommand lives in `egoloc/commands/<name>.py` with `register(subparsers)`; its handler
receives the parsed args and returns an exit status. Bad input raises InputError, printed here as
one line on stderr with exit status 2.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

from . import __version__
from .errors import InputError

COMMANDS = ["demo", "synth", "track", "locate", "evaluate", "bench", "convert", "review"]


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's usage errors are bad input too: exit 2, one line
        self.exit(2, f"egoloc: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="egoloc", description="Find hand-object contact and separation frames in egocentric video.")
    p.add_argument("--version", action="version", version=f"egoloc {__version__}")
    p.add_argument("--debug", action="store_true", help="show tracebacks of unexpected errors")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in COMMANDS:
        try:
            mod = importlib.import_module(f"egoloc.commands.{name}")
        except ModuleNotFoundError as e:
            if e.name == f"egoloc.commands.{name}":
                continue
            raise
        mod.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    # FFmpeg (inside OpenCV) prints its own lines for corrupt files; the one-line error is ours.
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
    parser = build_parser()
    args = parser.parse_args(argv)
    debug = args.debug or bool(os.environ.get("EGOLOC_DEBUG"))
    try:
        rc = args.func(args)
        return int(rc or 0)
    except InputError as e:
        print(f"egoloc: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # the file system refused (output under a file, no permission, disk full)
        where = f"{e.filename}: " if getattr(e, "filename", None) else ""
        print(f"egoloc: error: {where}{e.strerror or e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("egoloc: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # an EgoLoc bug, not the user's input: one line unless --debug
        if debug:
            raise
        msg = " ".join(f"{type(e).__name__}: {e}".split())
        print(f"egoloc: internal error: {msg} (rerun with --debug for a traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
