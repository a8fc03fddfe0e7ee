"""Atomic output: tables (Parquet or CSV, chosen by extension) and JSON.

Nothing is ever written in place: each file goes to a temporary sibling first and
is renamed over its target only when complete, so an interrupted or failed run
leaves either the old file or none -- never a partial one.
"""
from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Mapping

import numpy as np
import pandas as pd

from beadcol.common.errors import InputError

TABLE_SUFFIXES = (".parquet", ".csv")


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
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_table(df: pd.DataFrame, path: str | os.PathLike,
                metadata: Mapping[str, object] | None = None) -> Path:
    """Write ``df`` atomically as Parquet or CSV (by the extension of ``path``).

    ``metadata`` (parameters, units, inferred calibration) goes into the Parquet
    schema metadata under the key ``beadcol``, or into ``#``-prefixed JSON
    header lines of a CSV file.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in TABLE_SUFFIXES:
        raise InputError(f"{path}: expected a .parquet or .csv file name, got suffix {suffix!r}")
    meta = json.dumps(_jsonable(dict(metadata or {})), sort_keys=True)
    with atomic_path(path) as tmp:
        if suffix == ".parquet":
            import pyarrow as pa
            import pyarrow.parquet as pq
            table = pa.Table.from_pandas(df, preserve_index=False)
            md = dict(table.schema.metadata or {})
            md[b"beadcol"] = meta.encode()
            pq.write_table(table.replace_schema_metadata(md), tmp)
        else:
            with open(tmp, "w", newline="") as fh:
                fh.write(f"# beadcol {meta}\n")
                df.to_csv(fh, index=False)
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
    with open(path) as fh:
        first = fh.readline()
        if first.startswith("# beadcol "):
            meta = json.loads(first[len("# beadcol "):])
        else:
            fh.seek(0)
        return pd.read_csv(fh, comment=None), meta


def write_json(obj: Mapping[str, object], path: str | os.PathLike) -> Path:
    """Write ``obj`` as pretty JSON, atomically."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(_jsonable(dict(obj)), indent=2, sort_keys=True) + "\n")
    return path


def _jsonable(x):
    """Convert numpy scalars/arrays (recursively) into JSON-serialisable values.

    Non-finite floats become ``None`` (JSON has no NaN).
    """
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return [_jsonable(v) for v in x.tolist()]
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if np.isfinite(x) else None
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, Path):
        return str(x)
    return x


jsonable = _jsonable
