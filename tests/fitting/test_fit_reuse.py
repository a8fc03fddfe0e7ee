"""The key under which an analysed recording is reused: it changes with the recording, its
experiment.toml, and the analyser's code, and with nothing else."""
from __future__ import annotations

import shutil

from beadcol.common.runfolder import read_experiment
from beadcol.data import demo_dir
from beadcol.fitting import observed


def _run(tmp_path):
    run = tmp_path / "run"
    shutil.copytree(demo_dir() / "steel-n10-f21", run)
    return read_experiment(run), run / "video.avi"


def test_reuse_key_follows_the_analysers_code(tmp_path, monkeypatch):
    exp, video = _run(tmp_path)
    key = observed._reuse_key(exp, "video", video)
    assert observed._reuse_key(exp, "video", video) == key  # deterministic
    monkeypatch.setattr(observed, "analysis_version", lambda kind: "0.0.0+000000000000")
    assert observed._reuse_key(exp, "video", video) != key  # a changed analyser analyses again


def test_reuse_key_follows_the_recording(tmp_path):
    exp, video = _run(tmp_path)
    key = observed._reuse_key(exp, "video", video)
    with open(video, "ab") as f:
        f.write(b"\0")
    assert observed._reuse_key(exp, "video", video) != key


def test_analysis_versions_hash_each_analysers_sources():
    v, a = observed.analysis_version("video"), observed.analysis_version("audio")
    assert v != a and v.split("+")[0] == a.split("+")[0]
    assert len(v.split("+")[1]) == 12
