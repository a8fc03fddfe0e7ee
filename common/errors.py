"""Exception classes of beadcol.

Every error a user can provoke is one of these, and its message names the file,
field or frame at fault, what was expected and what was found.  They subclass
the built-ins so that ``except ValueError`` keeps working.
"""
from __future__ import annotations


class BeadcolError(Exception):
    """Base class of every beadcol error."""


class ParameterError(BeadcolError, ValueError):
    """A parameter is out of range or of the wrong type (names the field)."""


class InputError(BeadcolError, ValueError):
    """A recorded input (folder, file, frame, column) is missing or malformed."""


def check_finite(name: str, value, *, lo=None, hi=None, lo_open=False, hi_open=False,
                 unit: str = "") -> float:
    """Validate one scalar parameter and return it as float.

    Raises :class:`ParameterError` naming ``name``, the allowed range and the value.
    """
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name}: expected a number, got {value!r}") from None
    u = f" {unit}" if unit else ""
    if x != x or x in (float("inf"), float("-inf")):
        raise ParameterError(f"{name}: expected a finite number, got {value!r}")
    rng = _range_text(lo, hi, lo_open, hi_open)
    if lo is not None and (x < lo or (lo_open and x == lo)):
        raise ParameterError(f"{name}: expected {rng}{u}, got {value!r}")
    if hi is not None and (x > hi or (hi_open and x == hi)):
        raise ParameterError(f"{name}: expected {rng}{u}, got {value!r}")
    return x


def _range_text(lo, hi, lo_open, hi_open) -> str:
    if lo is not None and hi is not None:
        return f"a value in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    if lo is not None:
        return f"a value {'>' if lo_open else '>='} {lo:g}"
    if hi is not None:
        return f"a value {'<' if hi_open else '<='} {hi:g}"
    return "a finite number"
