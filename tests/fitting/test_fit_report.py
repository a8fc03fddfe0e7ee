"""The fit's report page, loaded in a real browser (headless Chromium).

Checks: the page loads, every image loads (a harness page reads the report's images
through an iframe), no console message is logged, the fitted value is on the page; a
screenshot is kept beside the test's outputs.  A negative control proves that a console
error and a missing image are caught.  Skips (with the reason) only when no Chromium is
installed (``apt-get install -y chromium``).
"""
from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from beadcol.fitting.calibration import simulated_video_run
from beadcol.fitting.design import Conditions
from beadcol.fitting.fit import FitSettings, fit_observed
from beadcol.fitting.report import write_report

BROWSER = next((b for b in ("chromium", "chromium-browser", "google-chrome") if shutil.which(b)),
               None)
pytestmark = pytest.mark.skipif(BROWSER is None, reason="no Chromium installed "
                                "(apt-get install -y chromium)")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--allow-file-access-from-files",
         "--enable-logging=stderr", "--v=0"]

HARNESS = """<!DOCTYPE html><html><body><iframe id="f" src="{src}" width="1000" height="800"></iframe>
<script>
document.getElementById('f').addEventListener('load', () => {{
  const d = document.getElementById('f').contentDocument;
  const imgs = Array.from(d.images).map(i => ({{src: i.getAttribute('src'),
                                               ok: i.complete && i.naturalWidth > 0}}));
  const e = d.getElementById('eps');
  const pre = document.createElement('pre'); pre.id = 'result';
  pre.textContent = JSON.stringify({{images: imgs, eps: e ? e.textContent : null,
                                     text: d.body.innerText}});
  document.body.appendChild(pre);
}});
</script></body></html>"""


def _load(page: Path, tmp: Path) -> tuple[dict, list[str]]:
    harness = tmp / f"harness_{page.parent.name}.html"
    harness.write_text(HARNESS.format(src=page.resolve().as_uri()))
    p = subprocess.run([BROWSER, *FLAGS, "--virtual-time-budget=8000", "--dump-dom",
                        harness.as_uri()], capture_output=True, text=True, timeout=120)
    m = re.search(r'<pre id="result">(.*?)</pre>', p.stdout, re.S)
    assert m, f"the harness did not run: {p.stdout[-500:]} {p.stderr[-1500:]}"
    import html
    console = [line for line in p.stderr.splitlines() if ":CONSOLE" in line]
    return json.loads(html.unescape(m.group(1))), console


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    c = Conditions(beads=10, diameter_m=2.99e-3, frequency_hz=21.0, amplitude_m=1.97e-3)
    run = simulated_video_run(c, 0.93, seed=11, cal_err_mm=0.05,
                              rng=np.random.default_rng(4), name="synthetic-0.93")
    res = fit_observed([run], settings=FitSettings(stages=0, points=10, replicates=3,
                                                   eps_range=(0.85, 0.99), periods=400))
    out = tmp_path_factory.mktemp("report")
    write_report(res, out)
    return res, out / "index.html"


def test_report_loads_with_every_image_and_no_console_message(report, tmp_path):
    res, page = report
    r, console = _load(page, tmp_path)
    assert r["images"], "no images on the page"
    assert all(i["ok"] for i in r["images"]), r["images"]
    assert console == [], console
    assert r["eps"] == f"{res.eps:.4f}"
    assert f"{res.eps_err:.4f}" in r["text"]
    shot = page.parent / "screenshot.png"
    subprocess.run([BROWSER, *FLAGS, "--hide-scrollbars", "--window-size=1000,2400",
                    f"--screenshot={shot}", page.resolve().as_uri()],
                   capture_output=True, timeout=120)
    assert shot.is_file() and shot.stat().st_size > 10_000


def test_harness_catches_a_broken_page(tmp_path):
    bad = tmp_path / "bad" / "index.html"
    bad.parent.mkdir()
    bad.write_text('<html><body><span id="eps">x</span><img src="missing.png">'
                   '<script>console.error("broken")</script></body></html>')
    r, console = _load(bad, tmp_path)
    assert [i["ok"] for i in r["images"]] == [False]
    assert any("broken" in line for line in console)
