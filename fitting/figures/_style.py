"""The figures' shared style and writer: one look, PNG + PDF + the plotted data as CSV."""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import pandas as pd

WIDTH_IN = 6.4
"""Figure width (inches): a page-wide figure; fonts are sized to stay legible printed."""

RC = {
    "font.size": 11, "axes.labelsize": 12, "axes.titlesize": 12, "legend.fontsize": 9.5,
    "xtick.labelsize": 10, "ytick.labelsize": 10, "lines.linewidth": 1.4, "lines.markersize": 5,
    "axes.grid": True, "grid.alpha": 0.3, "grid.linewidth": 0.6, "savefig.bbox": "tight",
    "figure.dpi": 100, "legend.frameon": False, "axes.spines.top": False,
    "axes.spines.right": False, "pdf.fonttype": 42,
}
COLORS = ("#1b6ca8", "#d1495b", "#2e933c", "#edae49", "#6a4c93", "#00798c", "#8d6a9f", "#3d405b")
MARKERS = ("o", "s", "^", "v", "D", "P", "X", "*")
PNG_DPI = 200


def figure(nrows: int = 1, ncols: int = 1, *, height_in: float | None = None, **kw):
    """A new figure in the house style: ``(fig, axes)``."""
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    plt.rcParams.update(RC)
    h = height_in if height_in is not None else 4.2 * nrows
    return plt.subplots(nrows, ncols, figsize=(WIDTH_IN, h), squeeze=False, **kw)


def save(fig, data: pd.DataFrame, out: Path, stem: str, meta: Mapping | None = None) -> list[Path]:
    """Write ``stem.png``, ``stem.pdf`` and the plotted data ``stem.csv`` (units in the columns)."""
    import matplotlib.pyplot as plt
    from beadcol.common.tables import atomic_path, write_table
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for ext, kw in (("png", {"dpi": PNG_DPI}), ("pdf", {})):
        target = out / f"{stem}.{ext}"
        with atomic_path(target) as tmp:
            fig.savefig(tmp, format=ext, **kw)
        paths.append(target)
    plt.close(fig)
    paths.append(write_table(data.reset_index(drop=True), out / f"{stem}.csv",
                             {"figure": stem, **dict(meta or {})}))
    return paths


def by_group(df: pd.DataFrame, key: str):
    """Groups of ``df`` by ``key`` with a colour and a marker each."""
    for k, (val, g) in enumerate(sorted(df.groupby(key), key=lambda t: t[0])):
        yield val, g, COLORS[k % len(COLORS)], MARKERS[k % len(MARKERS)]


def save_table(data: pd.DataFrame, out: Path, stem: str, meta: Mapping | None = None) -> Path:
    """Write a figure's extra data table ``stem.csv``."""
    from beadcol.common.tables import write_table
    out.mkdir(parents=True, exist_ok=True)
    return write_table(data.reset_index(drop=True), out / f"{stem}.csv", dict(meta or {}))
