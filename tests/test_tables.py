"""beadcol.common.tables: whole output folders, plain CSV with a sidecar, umask modes, JSON rounding."""
from __future__ import annotations

import json
import os
import stat

import pandas as pd
import pytest
from hypothesis import given, strategies as st

from beadcol.common.errors import ParameterError
from beadcol.common.tables import (OUTPUT_MARKER, check_output_dir, jsonable, output_dir,
                                   read_table, round_float, sidecar_path, write_json, write_table)


@pytest.fixture
def umask_027():
    old = os.umask(0o027)
    yield
    os.umask(old)


def _mode(p):
    return stat.S_IMODE(os.stat(p).st_mode)


def test_files_and_folders_get_the_umask_mode(tmp_path, umask_027):
    df = pd.DataFrame({"a": [1]})
    with output_dir(tmp_path / "out") as d:
        write_table(df, d / "t.parquet")
        write_table(df, d / "t.csv", {"k": 1})
        write_json({"x": 1}, d / "s.json")
    out = tmp_path / "out"
    assert _mode(out) == 0o750
    for name in ("t.parquet", "t.csv", "t.meta.json", "s.json", OUTPUT_MARKER):
        assert _mode(out / name) == 0o640, name


def test_csv_is_a_plain_table_with_a_sidecar(tmp_path):
    df = pd.DataFrame({"z_mm": [0.5, 1.5], "density_per_mm": [0.25, 0.75]})
    p = write_table(df, tmp_path / "density.csv", {"units": "mm"})
    pd.testing.assert_frame_equal(pd.read_csv(p), df)  # no header line to skip
    assert json.loads(sidecar_path(p).read_text()) == {"units": "mm"}
    back, meta = read_table(p)
    assert meta == {"units": "mm"}


def test_output_dir_replaces_an_earlier_output_whole(tmp_path):
    out = tmp_path / "run"
    with output_dir(out) as d:
        (d / "heights.parquet").write_text("old")
        (d / "summary.json").write_text("{}")
    with output_dir(out) as d:  # a second run that writes fewer files
        (d / "summary.json").write_text('{"new": 1}')
    assert sorted(p.name for p in out.iterdir()) == sorted([OUTPUT_MARKER, "summary.json"])
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_output_dir_keeps_the_old_output_when_the_work_fails(tmp_path):
    out = tmp_path / "run"
    with output_dir(out) as d:
        (d / "summary.json").write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with output_dir(out) as d:
            (d / "summary.json").write_text("partial")
            raise KeyboardInterrupt
    assert (out / "summary.json").read_text() == "old"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_output_dir_refuses_what_beadcol_did_not_write(tmp_path):
    (tmp_path / "afile").write_text("x")
    with pytest.raises(ParameterError, match="exists and is a file"):
        check_output_dir(tmp_path / "afile")
    run = tmp_path / "recording"
    run.mkdir()
    (run / "experiment.toml").write_text("")
    with pytest.raises(ParameterError, match="run folder"):
        check_output_dir(run)
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    with pytest.raises(ParameterError, match="did not write"):
        with output_dir(other):
            pass
    assert (other / "notes.txt").read_text() == "keep me"
    empty = tmp_path / "empty"
    empty.mkdir()
    assert check_output_dir(empty) == empty


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_unwritable_parent_is_found_before_the_work(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    os.chmod(ro, 0o555)
    try:
        with pytest.raises(ParameterError, match="not writable"):
            check_output_dir(ro / "out")
    finally:
        os.chmod(ro, 0o755)


def test_json_rounding():
    assert round_float(4.6000000000000005) == 4.6
    assert jsonable({"g": 4.6000000000000005, "n": float("nan"), "a": [1e-300, 0.0]}) == \
        {"g": 4.6, "n": None, "a": [1e-300, 0.0]}


@given(st.floats(allow_nan=False, allow_infinity=False))
def test_rounding_is_within_its_precision(x):
    r = round_float(x)
    assert abs(r - x) <= 1e-11 * abs(x)


def test_out_below_a_file_is_refused_before_the_work(tmp_path):
    (tmp_path / "afile").write_text("x")
    with pytest.raises(ParameterError, match="is not a folder"):
        check_output_dir(tmp_path / "afile" / "out")


@given(st.lists(st.floats(allow_nan=False, allow_infinity=False), max_size=5))
def test_json_without_rounding_round_trips_exactly(tmp_path_factory, xs):
    path = tmp_path_factory.mktemp("j") / "truth.json"
    write_json({"x": xs}, path, digits=None)
    assert json.loads(path.read_text())["x"] == xs
