"""``beadcol bench audio``: its options run and leave the analyser as they found it (no
timing is asserted: figures belong to the benchmark, not to tests)."""
from __future__ import annotations

import json

import pytest

import beadcol.acoustics.flight_times as ft
import beadcol.acoustics.locked as lk
import beadcol.acoustics.onsets as on
from beadcol.common.errors import ParameterError
from beadcol.benchmarks import audio as bench_audio


def test_stages_report_and_restore(capsys):
    before = {(m.__name__, n): getattr(m, n) for m in (ft, lk, on)
              for n in dir(m) if callable(getattr(m, n))}
    pool = on._pool
    assert bench_audio.main(["--duration-s", "1.5", "--repeats", "1", "--no-librosa",
                             "--snr-db", "20", "--stages", "--gamma", "4.3", "--json",
                             "--draws", "3"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["gamma"] == 4.3
    st = out["cases"][0]["stages"]
    names = {(r["stage"], r["thread"]) for r in st["stages"]}
    assert ("detect_onsets", "main") in names and ("refine_impact_times", "main") in names
    assert st["wall_ms"] > 0 and st["inline_wall_ms"] > 0
    case = out["cases"][0]
    assert case["oracle_z_min"] > 0 and case["oracle_missed_expected"] >= 0
    assert len(case["beadcol"]["missed_oracle_z"]) == case["beadcol"]["missed"]
    assert len(case["beadcol"]["missed_own_snr_db"]) == case["beadcol"]["missed"]
    assert 0 <= case["beadcol"]["missed_own_snr_ge"] <= case["beadcol"]["missed"]
    assert 0 < case["impacts_own_snr_ge"] <= case["impacts_true"]
    dr = case["draws"]
    assert dr["n"] == 3 and not dr["interrupted"]
    assert dr["missed"] >= case["beadcol"]["missed"] and dr["false"] >= case["beadcol"]["false"]
    assert dr["oracle_missed_expected"] == pytest.approx(3 * case["oracle_missed_expected"])
    assert dr["missed_own_snr_ge"] <= dr["missed"]
    assert 0 <= dr["missed_oracle_found"] <= dr["missed"] and dr["oracle_missed"] >= 0
    assert 0 <= case["beadcol"]["missed_oracle_found"] <= case["beadcol"]["missed"]
    after = {(m.__name__, n): getattr(m, n) for m in (ft, lk, on)
             for n in dir(m) if callable(getattr(m, n))}
    assert after == before and on._pool is pool


def test_gamma_must_lift_the_block():
    with pytest.raises(ParameterError, match="--gamma: expected > 1"):
        bench_audio.main(["--gamma", "0.8", "--no-librosa", "--repeats", "1"])


def test_text_table_names_the_oracle(capsys):
    """The printed table (not --json) runs through, with the oracle's columns and, for a
    case with missed landings, their oracle z."""
    assert bench_audio.main(["--duration-s", "1.5", "--repeats", "1", "--no-librosa",
                             "--snr-db", "-4", "--gamma", "4.6"]) == 0
    text = capsys.readouterr().out
    assert "oracle z_min" in text and "oracle missed" in text
    assert "missed landings at -4 dB have oracle z" in text


@pytest.mark.parametrize("workers", [1, 2])
def test_draws_interrupted_report_what_is_done(capsys, monkeypatch, workers):
    """Ctrl-C during --draws (here: while the second extra draw is scored): the draws
    done are reported (``interrupted``) and the bench stops after that case -- with the
    draws analysed here and by worker processes."""
    real = bench_audio._oracle_found
    calls = {"n": 0}

    def flaky(tr):  # (called for the timed case -- also draw 0 -- then each draw j)
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return real(tr)
    monkeypatch.setattr(bench_audio, "_oracle_found", flaky)
    assert bench_audio.main(["--duration-s", "1.5", "--repeats", "1", "--no-librosa",
                             "--snr-db", "20", "15", "--draws", "5", "--json",
                             "--workers", str(workers)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["cases"]) == 1
    dr = out["cases"][0]["draws"]
    assert dr["interrupted"] and dr["n"] == 2  # (the timed draw and one more)
