"""Atomic output: tables (Parquet or CSV, chosen by extension), JSON, and whole output folders.

Nothing is ever written in place.  Each file goes to a temporary sibling first and is
renamed over its target only when complete; an output folder is built under a temporary
name and swapped in whole (:func:`output_dir`), so an interrupted or failed run leaves the
old outputs or none -- never a partial or a mixed set.  Files get the mode the user's
umask gives (``0666 & ~umask``), as any program's do.

CSV files are plain tables that ``pandas.read_csv`` reads as they are; their metadata
(parameters, units, calibration) goes into a JSON sidecar ``NAME.meta.json`` beside them.
Parquet files carry it in their schema metadata under the key ``beadcol``.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Mapping

import numpy as np
import pandas as pd

from beadcol.common.errors import InputError, ParameterError

TABLE_SUFFIXES = (".parquet", ".csv")
OUTPUT_MARKER = ".beadcol-output"
"""The file that marks a folder as written by beadcol (and so replaceable by it)."""
JSON_DIGITS = 12
"""Significant digits of floats written to JSON (beyond every measured precision)."""


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def file_mode() -> int:
    """The mode a new file gets under the current umask (``0o666 & ~umask``)."""
    return 0o666 & ~_umask()


@contextmanager
def atomic_path(target: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; rename it onto ``target`` on success."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp" + target.suffix,
                               dir=target.parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        if tmp.exists():
            os.chmod(tmp, file_mode())
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def check_output_dir(path: str | os.PathLike, *, option: str = "--out") -> Path:
    """Check, before any work, that ``path`` can become an output folder; returns it.

    Allowed: a path that does not exist (its nearest existing parent writable), an empty
    folder, or a folder beadcol wrote before (it holds :data:`OUTPUT_MARKER`), which
    :func:`output_dir` then replaces whole.  Anything else -- a file, a run folder with
    recordings, a folder of other files -- is refused with a :class:`ParameterError`
    naming ``option``, so that nothing a user made is ever overwritten.
    """
    p = Path(path)
    if p.exists():
        if not p.is_dir():
            raise ParameterError(f"{option}: {p} exists and is a file; expected a folder "
                                 "(new, empty, or an earlier beadcol output)")
        if (p / "experiment.toml").exists():
            raise ParameterError(f"{option}: {p} is a run folder (it holds experiment.toml); "
                                 "outputs never go into a recording's folder")
        if any(p.iterdir()) and not (p / OUTPUT_MARKER).exists():
            raise ParameterError(f"{option}: {p} holds files beadcol did not write (no "
                                 f"{OUTPUT_MARKER}); choose a new folder or empty this one")
        parent = p.parent
    else:
        parent = p.parent
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
        if not parent.is_dir():
            raise ParameterError(f"{option}: cannot create {p}: {parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ParameterError(f"{option}: cannot write {p}: {parent} is not writable")
    return p


@contextmanager
def output_dir(path: str | os.PathLike, *, option: str = "--out",
               marker: Mapping[str, object] | None = None) -> Iterator[Path]:
    """Build an output folder under a temporary name; swap it in whole on success.

    Yields an empty temporary folder beside ``path``.  When the block ends without an
    exception the folder gets :data:`OUTPUT_MARKER` (holding ``marker`` as JSON) and
    replaces ``path`` -- an earlier output there is removed, never mixed with the new
    files.  On an exception (Ctrl-C included) the temporary folder is removed and ``path``
    keeps what it had.  ``path`` is checked first (:func:`check_output_dir`).
    """
    target = check_output_dir(path, option=option)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    os.chmod(tmp, 0o777 & ~_umask())
    old = None
    try:
        yield tmp
        with open(tmp / OUTPUT_MARKER, "w") as fh:
            fh.write(json.dumps(jsonable(dict(marker or {})), sort_keys=True) + "\n")
        os.chmod(tmp / OUTPUT_MARKER, file_mode())
        if target.exists():
            old = target.with_name(f".{target.name}.{os.getpid()}.old")
            os.replace(target, old)
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
        if old is not None and old.exists():
            shutil.rmtree(old, ignore_errors=True)


def sidecar_path(path: str | os.PathLike) -> Path:
    """The JSON metadata file beside a CSV table: ``NAME.csv`` -> ``NAME.meta.json``."""
    path = Path(path)
    return path.with_name(path.stem + ".meta.json")


def write_table(df: pd.DataFrame, path: str | os.PathLike,
                metadata: Mapping[str, object] | None = None) -> Path:
    """Write ``df`` atomically as Parquet or CSV (by the extension of ``path``).

    ``metadata`` (parameters, units, inferred calibration) goes into the Parquet schema
    metadata under the key ``beadcol``, or, for CSV, into the sidecar
    :func:`sidecar_path` (written only when there is metadata).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in TABLE_SUFFIXES:
        raise ParameterError(f"{path}: expected a .parquet or .csv file name, got suffix {suffix!r}")
    meta = jsonable(dict(metadata or {}))
    if suffix == ".parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq
        with atomic_path(path) as tmp:
            table = pa.Table.from_pandas(df, preserve_index=False)
            md = dict(table.schema.metadata or {})
            md[b"beadcol"] = json.dumps(meta, sort_keys=True).encode()
            pq.write_table(table.replace_schema_metadata(md), tmp)
    else:
        with atomic_path(path) as tmp:
            df.to_csv(tmp, index=False)
        if meta:
            write_json(meta, sidecar_path(path))
    return path


def read_table(path: str | os.PathLike) -> tuple[pd.DataFrame, dict]:
    """Read a table written by :func:`write_table`; returns ``(frame, metadata)``."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    if path.suffix.lower() == ".parquet":
        import pyarrow.parquet as pq
        t = pq.read_table(path)
        raw = (t.schema.metadata or {}).get(b"beadcol", b"{}")
        return t.to_pandas(), json.loads(raw)
    meta: dict = {}
    side = sidecar_path(path)
    if side.is_file():
        meta = json.loads(side.read_text())
    return pd.read_csv(path), meta


def write_json(obj: Mapping[str, object], path: str | os.PathLike, *,
               digits: int | None = JSON_DIGITS) -> Path:
    """Write ``obj`` as pretty JSON, atomically.

    Floats are rounded to ``digits`` significant digits; ``digits=None`` keeps them
    exact (shortest round-trip repr), as ground-truth files of the forward models need.
    """
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(jsonable(dict(obj), digits=digits), indent=2, sort_keys=True,
                                  allow_nan=False) + "\n")
    return path


def round_float(x: float, digits: int = JSON_DIGITS) -> float:
    """``x`` rounded to ``digits`` significant digits (``4.6000000000000005`` -> ``4.6``)."""
    if x == 0 or not math.isfinite(x):
        return x
    return float(f"{x:.{digits}g}")


def jsonable(x, digits: int | None = JSON_DIGITS):
    """Convert numpy scalars and arrays (recursively) into JSON values.

    Floats are rounded to ``digits`` significant digits (``None``: kept exact);
    non-finite floats become ``None`` (JSON has no NaN).
    """
    if isinstance(x, Mapping):
        return {str(k): jsonable(v, digits) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v, digits) for v in x]
    if isinstance(x, np.ndarray):
        return [jsonable(v, digits) for v in x.tolist()]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        if not math.isfinite(x):
            return None
        return x if digits is None else round_float(x, digits)
    if isinstance(x, Path):
        return str(x)
    return x


_jsonable = jsonable
