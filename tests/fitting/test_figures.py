"""beadcol.fitting.figures: figures build from tables alone, with files and unit-named columns."""
from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from beadcol.fitting import figures as F
from beadcol.fitting.sweep import expand


def _fig6_table():
    rows = []
    for n in (8, 10):
        for f in (20.0, 200.0):
            for g in (2.0, 5.0, 10.0):
                aw = g * 9.81 / (2 * math.pi * f)
                rows.append({"beads": n, "eps": 0.92, "frequency_hz": f, "gamma": g,
                             "amplitude_mm": 1e3 * aw / (2 * math.pi * f),
                             "tau_d_s": 0.3 * g / f / n, "lambda": 3.0 - 0.1 * n})
    return pd.DataFrame(rows)


def test_figure_6_from_a_tiny_table(tmp_path):
    from beadcol.fitting.figures import fig06
    files = fig06.plot("6", {"fig4_6": _fig6_table()}, tmp_path, None)
    assert [p.suffix for p in files] == [".png", ".pdf", ".csv"]
    for p in files:
        assert p.is_file() and p.stat().st_size > 1000 if p.suffix != ".csv" else p.stat().st_size > 0
    csv = pd.read_csv(tmp_path / "fig6.csv")
    assert len(csv) == 12
    # every column names its unit or says it is dimensionless (or is a count/parameter)
    assert {"frequency_hz", "tau_d_s", "amplitude_mm", "tau_d_times_f_dimensionless"} <= set(csv.columns)
    assert np.allclose(csv["tau_d_times_f_dimensionless"], csv["tau_d_s"] * csv["frequency_hz"])
    meta = json.loads((tmp_path / "fig6.meta.json").read_text())
    assert meta["figure"] == "fig6"


def test_every_figure_spec_expands_and_quick_is_smaller():
    for name in ("fig2", "fig3", "fig4_6", "fig5", "fig7a", "fig7b", "fig8a", "fig8b", "fig9",
                 "fig10", "fig11", "fig12_14", "fig15", "stability"):
        full = expand(F.sweep_spec(name, quick=False))
        quick = expand(F.sweep_spec(name, quick=True))
        assert 0 < len(quick) <= len(full)


def test_figure_ids_cover_the_paper():
    ids = set(F.figure_ids())
    assert {"2", "3a", "3b", "3c", "4", "5", "6", "7a", "7b", "8a", "8b", "9", "10", "11",
            "12", "13", "14", "15"} <= ids


def test_unknown_figure_is_refused_before_work(tmp_path):
    from beadcol.common.errors import ParameterError
    with pytest.raises(ParameterError, match="unknown figure"):
        F.make_figures(["99"], tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_cli_figures_json_names_the_files(tmp_path, capsys):
    from beadcol.fitting.cli import main
    rc = main(["figures", "--only", "14", "--quick", "--workers", "1", "--json", "-q",
               "--out", str(tmp_path / "figs")])
    assert rc == 0
    d = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(d) >= {"figures", "scaling", "core_hours"}
    files = d["figures"]["14"]
    assert [f.rsplit(".", 1)[1] for f in files] == ["png", "pdf", "csv"]
    csv = pd.read_csv(files[2])
    assert {"t_s", "z1_m", "z5_m", "eps", "method"} <= set(csv.columns) and len(csv) > 100


def test_cli_sweep_json_keys(tmp_path, capsys):
    from beadcol.fitting.cli import main
    spec = tmp_path / "s.toml"
    spec.write_text('[sweep]\nperiods = 50\nseeds = [1]\nobservables = ["h_cm"]\n'
                    '[params]\nbeads = [3, 4]\neps = 0.9\ngamma = 3.0\n')
    assert main(["sweep", str(spec), "--workers", "1", "--json", "--out", str(tmp_path / "o")]) == 0
    d = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert (d["runs"], d["done"], d["cached"], d["failed"]) == (2, 2, 0, 0)
    t = pd.read_parquet(d["table"])
    assert list(t["beads"]) == [3, 4] and t["h_cm_m"].notna().all()
