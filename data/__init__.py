"""The paper's reference values and the demo run folders.

* :func:`paper_reference` -- the scaling constants (Eqs. 11-17), the conditions of the
  figures and experiments, and the materials' restitution coefficients of Luding et al.,
  Phys. Rev. E 49, 1634 (1994), each with its source in the paper (``paper.toml``);
* :func:`demo_dir` -- the folder of the shipped demo runs (``demo/``).
"""
from __future__ import annotations

import tomllib
from functools import lru_cache
from pathlib import Path

__all__ = ["paper_reference", "demo_dir"]

_HERE = Path(__file__).resolve().parent


@lru_cache(maxsize=1)
def _load() -> dict:
    with open(_HERE / "paper.toml", "rb") as fh:
        return tomllib.load(fh)


def paper_reference() -> dict:
    """The parsed ``paper.toml`` (a fresh copy: callers may modify it).

    Examples
    --------
    >>> ref = paper_reference()
    >>> ref["scaling"]["X_c"]["value"]
    3.09
    """
    import copy
    return copy.deepcopy(_load())


def demo_dir() -> Path:
    """The folder holding the demo run folders (one sub-folder per run)."""
    return _HERE / "demo"
