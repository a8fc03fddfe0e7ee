"""The built wheel, installed in a fresh virtual environment, imports and runs.

The editable install maps the source folders onto ``beadcol.*``; a wheel must carry the
same package tree (and its data) on its own.  The fresh environment gets the wheel only;
the dependencies (numpy, numba, ...) come from the test environment's site-packages through
a path entry, whose ``.pth`` files -- the editable install's among them -- are not run.
"""
from __future__ import annotations

import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel_env(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                        "-q", "-w", str(tmp / "dist"), str(ROOT)], capture_output=True, text=True,
                       timeout=600)
    if r.returncode != 0 and "No module named" in r.stderr:
        pytest.skip(f"cannot build a wheel here: {r.stderr.strip()[-200:]}")
    assert r.returncode == 0, r.stderr
    whl = next((tmp / "dist").glob("beadcol-*.whl"))
    env = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(env)], check=True)
    py = env / "bin" / "python"
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(site),
                    str(whl)], check=True, capture_output=True, timeout=600)
    (site / "beadcol_test_deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    return whl, py, tmp


def test_wheel_holds_one_package_with_its_data(wheel_env):
    whl, _, _ = wheel_env
    names = zipfile.ZipFile(whl).namelist()
    tops = {n.split("/")[0] for n in names if not n.split("/")[0].endswith((".dist-info", ".data"))}
    assert tops == {"beadcol"}
    for sub in ("sim", "vision", "acoustics", "fitting", "common", "data", "benchmarks"):
        assert f"beadcol/{sub}/__init__.py" in names, sub
    assert "beadcol/data/paper.toml" in names
    assert any(n.startswith("beadcol/data/demo/") and n.endswith("experiment.toml") for n in names)
    assert not any(n.startswith("beadcol/tests/") for n in names)


def test_wheel_imports_and_runs_in_a_fresh_venv(wheel_env):
    _, py, tmp = wheel_env
    code = ("import beadcol, beadcol.sim, beadcol.vision, beadcol.acoustics, beadcol.fitting.cli; "
            "from beadcol.data import paper_reference; "
            "print(beadcol.__file__); print(paper_reference()['scaling']['X_c']['value'])")
    r = subprocess.run([str(py), "-c", code], capture_output=True, text=True, cwd=tmp, timeout=300)
    assert r.returncode == 0, r.stderr
    where, xc = r.stdout.split()
    assert str(ROOT) not in where and "venv" in where  # the wheel's copy, not the source tree
    assert float(xc) == 3.09
    r = subprocess.run([str(py), "-m", "beadcol", "--version"], capture_output=True, text=True,
                       cwd=tmp, timeout=300)
    assert r.returncode == 0 and r.stdout.startswith("beadcol "), r.stderr
    r = subprocess.run([str(py), "-m", "beadcol", "simulate", "--beads", "2", "--periods", "20",
                        "--json", "-q", "--out", str(tmp / "sim-out")], capture_output=True,
                       text=True, cwd=tmp, timeout=900)
    assert r.returncode == 0, r.stderr
    assert '"h_cm_m"' in r.stdout.splitlines()[-1]
