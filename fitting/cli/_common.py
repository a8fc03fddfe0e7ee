"""The conventions every ``beadcol`` subcommand shares (private to the command line).

* ``--out DIR``: where the command's files go.  Default ``beadcol-out/COMMAND[/NAME]`` in
  the working directory, for every command.  The folder is checked before any work starts
  and is replaced whole when the command succeeds (:func:`beadcol.common.tables.output_dir`):
  never a mix of old and new files, never a folder beadcol did not write.
* ``--json``: one JSON object on the last line of stdout; units in the key names (SI or
  suffixed: ``h_cm_m``, ``h_cm_mm``); floats to 12 significant digits.
* ``-q/--quiet``: no progress bar and no report; warnings are still shown.
* ``-v/--verbose``: INFO messages of each stage (``-vv``: also DEBUG, and the traceback of
  an internal error).
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

DEFAULT_OUT = Path("beadcol-out")


def add_common_args(p: argparse.ArgumentParser, *, out: bool = True,
                    out_help: str | None = None) -> None:
    """Add ``--out``, ``--json``, ``-q`` and ``-v`` to a subcommand's parser."""
    g = p.add_argument_group("output and messages (the same for every command)")
    if out:
        g.add_argument("--out", metavar="DIR", type=Path, default=None,
                       help=out_help or f"output folder (default {DEFAULT_OUT}/{p.prog.split()[-1]}/...); "
                            "replaced whole when the command succeeds")
    g.add_argument("--json", action="store_true",
                   help="print one JSON object on stdout (units in the key names)")
    g.add_argument("-q", "--quiet", action="store_true",
                   help="no progress bar and no report (warnings are still shown)")
    g.add_argument("-v", "--verbose", action="count", default=0,
                   help="log each stage (-vv: debug messages and tracebacks)")


def out_dir(args, command: str, *names: str) -> Path:
    """The command's output folder: ``--out`` or ``beadcol-out/COMMAND/NAMES...``, checked.

    Raises :class:`~beadcol.common.errors.ParameterError` (exit 2) before any work when
    the folder cannot be written or holds files beadcol did not write.
    """
    from beadcol.common.tables import check_output_dir
    path = args.out if getattr(args, "out", None) is not None else DEFAULT_OUT.joinpath(command, *names)
    return check_output_dir(path)


def compile_notice(args, module: str, kernel: str, typical_s: float) -> None:
    """Before the work, once the arguments are checked: say so if kernels must compile."""
    if not args.quiet:
        from beadcol.common.jit import compile_notice as notice
        notice(module, kernel, typical_s)


def progress(args) -> bool:
    """Whether to draw progress bars: not with ``-q``, and only on a terminal."""
    return not args.quiet and sys.stderr.isatty()


def setup_logging(args) -> None:
    """Warnings always; INFO with ``-v``; DEBUG with ``-vv``."""
    level = logging.WARNING
    if getattr(args, "verbose", 0) >= 2:
        level = logging.DEBUG
    elif getattr(args, "verbose", 0) == 1:
        level = logging.INFO
    root = logging.getLogger("beadcol")
    root.setLevel(level)
    if not root.handlers:
        h = logging.StreamHandler(sys.stderr)
        h.setFormatter(logging.Formatter("%(name)s: %(levelname)s: %(message)s"))
        root.addHandler(h)
        root.propagate = False


def fmt(x, digits: int = 4) -> str:
    """A number for human output: ``digits`` significant digits, no float noise."""
    try:
        xf = float(x)
    except (TypeError, ValueError):
        return str(x)
    if xf != xf:
        return "n/a"
    return f"{xf:.{digits}g}"
