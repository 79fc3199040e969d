"""The `egoloc` command line: a thin layer that parses arguments and calls the Python API.

Each subcommand lives in `egoloc/commands/<name>.py` with `register(subparsers)`; its handler
receives the parsed args and returns an exit status. Bad input raises InputError, printed here as
one line on stderr with exit status 2; so is a missing package (with the command that installs it).
"""
from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import threading
import warnings

from . import __version__
from .errors import InputError, is_missing_package, missing_dependency
from .interrupts import hold_until_exit, raise_interrupted, resend_lost

DEBUG_HELP = "show tracebacks of unexpected errors (anywhere on the command line)"
QUIET_HELP = "no progress on stderr (warnings, errors and the summary on stdout stay)"
COMMANDS = ["demo", "synth", "track", "locate", "evaluate", "bench", "convert", "review", "methods"]
USE_CACHE = {"demo", "track", "locate", "evaluate", "bench"}     # commands that write under EGOLOC_CACHE
#: commands that write progress to stderr: each takes --quiet (review and methods write none)
QUIET = {"demo", "synth", "track", "locate", "evaluate", "bench", "convert"}


class _Parser(argparse.ArgumentParser):
    """exit 2 with one line for usage errors, and no abbreviated flags: `--hand` is never taken
    for `--hands`, nor `--job` for `--jobs` (a flag the user did not type)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message):  # argparse's usage errors are bad input too: exit 2, one line
        self.exit(2, f"egoloc: error: {message}\n")


def short_usage(p: argparse.ArgumentParser) -> str:
    """`PROG POSITIONALS --required X [options]`: the usage line of a command, whose full list of
    flags is its help (argparse's own usage lists every flag: 12 lines for locate)."""
    parts = []
    for a in p._actions:
        if a.option_strings and a.required:
            parts.append(f"{a.option_strings[0]} {a.metavar or a.dest.upper()}")
        elif not a.option_strings and a.nargs != argparse.SUPPRESS:
            m = a.metavar or a.dest
            parts.append({"+": f"{m} [{m} ...]", "?": f"[{m}]", "*": f"[{m} ...]"}.get(a.nargs, m))
    return " ".join(["%(prog)s", *parts, "[options]"])


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="egoloc", description="Find hand-object contact and separation frames in egocentric video.")
    p.add_argument("--version", action="version", version=f"egoloc {__version__}")
    p.add_argument("--debug", action="store_true", help=DEBUG_HELP)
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
    for name, sp in sub.choices.items():
        common = sp.add_argument_group("common options")
        if name in QUIET:
            common.add_argument("--quiet", action="store_true", help=QUIET_HELP)
        # `egoloc locate ... --debug` works as well as `egoloc --debug locate`
        common.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=DEBUG_HELP)
        sp.usage = short_usage(sp)
    return p


def run() -> None:
    """The `egoloc` program: `main`, then exit with its status. From the moment main's work ends,
    SIGINT and SIGTERM are held (interrupts.hold_until_exit), so a Ctrl-C as the program ends
    leaves its exit status as it was, not a kill by the signal in Python's teardown."""
    try:
        rc = main(program=True)
    except KeyboardInterrupt as e:    # a signal in the instant before main could hold it
        hold_until_exit()
        rc = 128 + getattr(e, "signum", signal.SIGINT)
    sys.exit(rc)


def main(argv: list[str] | None = None, *, program: bool = False) -> int:
    """Run one command line; returns the exit status. `program`: called by `run` (the process
    ends next), so the signals are held from the end of the work on."""
    # FFmpeg (inside OpenCV) prints its own lines for corrupt files; the one-line error is ours.
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
    parser = build_parser()
    args = parser.parse_args(argv)
    debug = args.debug or bool(os.environ.get("EGOLOC_DEBUG"))
    # SIGTERM (timeout, systemd, Kubernetes) stops a run like Ctrl-C does: unwinding, so atomic
    # writes clean up, worker processes are stopped, and the exit status says which signal; either
    # waits for an import in progress to end (interrupts.py)
    main_thread = threading.current_thread() is threading.main_thread()
    old_term = signal.signal(signal.SIGTERM, raise_interrupted) if main_thread else None
    old_int = signal.signal(signal.SIGINT, raise_interrupted) if main_thread else None
    old_unraisable = sys.unraisablehook
    if main_thread:   # a signal that lands in a finalizer is sent again, not printed and lost
        sys.unraisablehook = resend_lost(old_unraisable)
    old_pw = os.environ.get("PYTHONWARNINGS")
    quiet_numpy = warnings.catch_warnings()
    quiet_numpy.__enter__()
    if not debug:
        # noise, not news: numpy's divide/overflow/invalid warnings (the pipeline turns such values
        # into NaN, unknown, itself) and matplotlib's "Glyph ... missing from font" for a clip name
        # its font cannot draw; PYTHONWARNINGS carries the choice to worker processes
        warnings.filterwarnings("ignore", category=RuntimeWarning)
        warnings.filterwarnings("ignore", message="Glyph", category=UserWarning)
        # libraries' notes to their own developers (protobuf's C types on Python 3.12, PyAV renames)
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        os.environ["PYTHONWARNINGS"] = ",".join(filter(None, [old_pw, "ignore::RuntimeWarning",
                                                               "ignore:Glyph:UserWarning",
                                                               "ignore::DeprecationWarning"]))
    try:
        if args.command in USE_CACHE:
            from .cache import check_cache_root

            check_cache_root()
        rc = args.func(args)
        return int(rc or 0)
    except InputError as e:
        print(f"egoloc: error: {e}", file=sys.stderr)
        return 2
    except ImportError as e:  # a part of the installation is missing: name the install command
        if debug:
            raise
        if is_missing_package(e):
            print(f"egoloc: error: {missing_dependency(e)}", file=sys.stderr)
            return 2
        return _internal(e)
    except OSError as e:  # the file system refused (output under a file, no permission, disk full)
        where = f"{e.filename}: " if getattr(e, "filename", None) else ""
        print(f"egoloc: error: {where}{e.strerror or e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        signum = getattr(e, "signum", signal.SIGINT)
        print(f"egoloc: interrupted ({signal.Signals(signum).name}); finished outputs are kept "
              "(a batch resumes with --skip-existing)", file=sys.stderr)
        return 128 + signum
    except Exception as e:  # an EgoLoc bug, not the user's input: one line unless --debug
        if debug:
            raise
        return _internal(e)
    finally:
        if program:
            hold_until_exit()
        quiet_numpy.__exit__(None, None, None)
        if old_pw is None:
            os.environ.pop("PYTHONWARNINGS", None)
        else:
            os.environ["PYTHONWARNINGS"] = old_pw
        if main_thread and not program:   # a program's signals stay ignored until it exits
            signal.signal(signal.SIGTERM, old_term)
            signal.signal(signal.SIGINT, old_int)
            sys.unraisablehook = old_unraisable


def _internal(e: BaseException) -> int:
    msg = " ".join(f"{type(e).__name__}: {e}".split())
    print(f"egoloc: internal error: {msg} (rerun with --debug for a traceback)", file=sys.stderr)
    return 1


if __name__ == "__main__":  # pragma: no cover
    run()
