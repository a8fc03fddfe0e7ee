"""The ``beadcol`` command line: one thin argparse layer over the public API.

Each subcommand lives in its own module of this package and exposes
``register(subparsers)``; :func:`main` wires them up.  No physics or image processing
happens here.  The options every command shares are in :mod:`._common`.

Exit codes: 0 success; 1 bad or unreadable input data (the message names the
file/field/frame); 2 bad command-line arguments or parameters (found before any work);
3 an internal error (a bug: the message says so; ``-vv`` shows the traceback);
130 interrupted (finished work is kept); 141 stdout closed early (e.g. ``| head``).
"""
from __future__ import annotations

import argparse
import importlib
import json
import os
import sys

from beadcol.common.errors import InputError, ParameterError

# subcommand modules, in --help order
_SUBCOMMANDS = ("simulate", "video", "audio", "fit", "demo", "sweep", "figures", "warmup",
               "bench")

EXIT_CODES = """exit codes:
  0    success
  1    bad or unreadable input data (the message names the file, field or frame)
  2    bad arguments or parameters (found before any work starts)
  3    internal error (a bug: please report it; -vv shows the traceback)
  130  interrupted (work already finished is kept)
  141  stdout closed early (e.g. piped into head)"""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    from beadcol import __version__
    p = _Parser(prog="beadcol",
                description="Vibrated one-dimensional columns of beads: event-driven simulation, "
                            "CCD-video and microphone analysis, restitution fits "
                            "(after Luding et al., Phys. Rev. E 49, 1634, 1994).",
                epilog="Run 'beadcol COMMAND --help' for each command's options and outputs.\n\n"
                       + EXIT_CODES,
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"beadcol {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in _SUBCOMMANDS:
        importlib.import_module(f"beadcol.fitting.cli.{name}").register(sub)
    return p


def emit_json(obj) -> None:
    """Print one JSON object on one line on stdout (the ``--json`` contract)."""
    from beadcol.common.tables import jsonable
    sys.stdout.write(json.dumps(jsonable(obj), allow_nan=False) + "\n")
    sys.stdout.flush()


def _quiet_broken_pipe() -> int:
    # the reader went away: send the rest of our output nowhere and leave quietly
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except OSError:
        pass
    return 141


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    from beadcol.fitting.cli._common import setup_logging
    setup_logging(args)
    name = f"beadcol {args.command}"
    try:
        rc = args.func(args)
        sys.stdout.flush()
    except ParameterError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    except InputError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return _quiet_broken_pipe()
    except Exception as exc:  # a bug: one line, the traceback on request
        if getattr(args, "verbose", 0) >= 2:
            import traceback
            traceback.print_exc()
        print(f"{name}: internal error: {type(exc).__name__}: {exc} (a bug: please report it "
              "with the command line; -vv shows the traceback)", file=sys.stderr)
        return 3
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
