"""The ``beadcol`` command line: one thin argparse layer over the public API.

Each subcommand lives in its own module of this package and exposes
``register(subparsers)``; :func:`main` wires them up.  No physics or image
processing happens here.

Exit codes: 0 success; 1 bad or unreadable input data (the message names the
file/field/frame); 2 bad command-line arguments or parameters; 130 interrupted.
"""
from __future__ import annotations

import argparse
import importlib
import json
import sys

from beadcol.common.errors import InputError, ParameterError

# subcommand modules, in --help order; a module that fails to import is a bug, not hidden
_SUBCOMMANDS = ("simulate", "video", "audio", "bench")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints usage; keep it short)
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="beadcol",
                description="Vibrated one-dimensional columns of beads: event-driven simulation, "
                            "CCD-video and microphone analysis, restitution fits "
                            "(after Luding et al., Phys. Rev. E 49, 1634, 1994).",
                epilog="Run 'beadcol COMMAND --help' for each command's options and outputs.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in _SUBCOMMANDS:
        try:
            mod = importlib.import_module(f"beadcol.fitting.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"beadcol.fitting.cli.{name}":
                continue  # this stage has not landed yet
            raise
        mod.register(sub)
    return p


def emit_json(obj) -> None:
    """Print one JSON object on one line on stdout (the ``--json`` contract)."""
    from beadcol.common.tables import jsonable
    sys.stdout.write(json.dumps(jsonable(obj), allow_nan=False) + "\n")
    sys.stdout.flush()


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        rc = args.func(args)
    except ParameterError as exc:
        print(f"beadcol {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except InputError as exc:
        print(f"beadcol {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"beadcol {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
