"""Logging of beadcol: module loggers under ``beadcol.<stage>``, one :func:`quiet`."""
from __future__ import annotations

import logging


def quiet(on: bool = True, *, logger: str = "beadcol") -> None:
    """Silence (``on=True``) or restore (``on=False``) the INFO messages of beadcol.

    Warnings and errors are still shown.  ``logger`` narrows it to one stage, e.g.
    ``'beadcol.vision'``; each stage's ``quiet`` is this function bound to its logger.
    """
    logging.getLogger(logger).setLevel(logging.WARNING if on else logging.NOTSET)
