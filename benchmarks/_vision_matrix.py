"""The robustness matrix of ``beadcol bench vision``: every nuisance alone and all together.

Each case is a run folder rendered by one of two forward models written apart -- the first,
:mod:`beadcol.vision.synthetic` (its nuisances are :data:`FIRST_CASES`, camera settings), and
the second, :mod:`beadcol.vision.synthetic_lab` (its own :data:`LAB_CASES`) -- from the
event-driven simulation's trajectory of the reference steel column (d = 2.99 mm, f = 21 Hz,
eps = 0.92) at N beads and Gamma, with and without ``camera.mm_per_px`` in experiment.toml.
The analysis (:func:`beadcol.vision.analyse_run`, full path) is scored against the truth of
the same frames: h_cm's error in % of d, the density profile's L1 distance to the truth's
histogram on the analyser's bins in units of N (``integral |rho - rho_true| dz / N``), and
whether it refused.  Targets: |h_cm error| < 1 % d, L1 < 0.1 N, none refused.

The clean case's speed is a ratio of frame rates measured in this process against the
analyser of a given git revision (``--baseline-ref``), extracted with ``git archive`` into a
package of its own (``_vision_baseline``; its imports of ``beadcol.vision`` rewritten), the
two timed alternately on the same video (medians).  The extracted package is kept, with its
numba cache, in the system's temporary folder (``beadcol-vision-baseline-SHA``, one per
revision), so that later benches of the same baseline neither extract nor compile it again;
delete those folders to reclaim the space.
"""
from __future__ import annotations

import math
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

D_MM = 2.99
FREQ_HZ = 21.0


def _first_cases():
    """The first forward model's cases: name -> camera (from a clean camera) and render options."""
    from beadcol.vision.synthetic import DEMO_CAMERA
    clean = replace(DEMO_CAMERA, glare_electrons=0.0, vignetting=0.0, hot_pixels=0, tilt_deg=0.0,
                    format="ffv1", fiducial_offset_mm=5.0)
    cases = {
        "clean": (clean, {}),
        "glare": (replace(clean, glare_electrons=1500.0), {}),
        "glare_on_column": (replace(clean, glare_electrons=800.0, glare_xy_px=(47.0, 230.0),
                                    glare_sigma_px=6.0), {}),
        "vignetting": (replace(clean, vignetting=0.3), {}),
        "tilt": (replace(clean, tilt_deg=2.5), {}),
        "hot_pixels": (replace(clean, hot_pixels=12), {}),
        "mjpg": (replace(clean, format="mjpg", quality=80), {}),
        "mp4v": (replace(clean, format="mp4v"), {}),
        "dropped_frames": (clean, {"drop": 0.01}),
        "long_exposure": (replace(clean, exposure_ms=4.0), {}),
        "defocus": (replace(clean, psf_sigma_px=2.2), {}),
        "faint": (replace(clean, dot_electrons=1200.0, fiducial_electrons=1200.0), {}),
        "no_fiducial": (replace(clean, fiducial_offset_mm=None), {}),
        "big_fiducial": (replace(clean, fiducial_electrons=6000.0), {}),
    }
    cases["all"] = (replace(clean, glare_electrons=1500.0, vignetting=0.3, tilt_deg=2.5,
                            hot_pixels=12, format="mjpg", quality=80, exposure_ms=2.0,
                            psf_sigma_px=1.8, fiducial_electrons=6000.0), {"drop": 0.01})
    return cases


def _tall_enough(cam, tr):
    """The camera with a picture tall enough for the whole trajectory (5 mm above the highest
    bead, the plate 60 px above the bottom edge), and wide enough that a tilted column stays
    30 px inside it from the plate to the top edge (the picture widened, the column centred)."""
    top_mm = float(np.max(tr.z_m)) * 1e3 + D_MM / 2 + 5.0
    h = max(cam.height_px, int(math.ceil(top_mm / cam.mm_per_px)) + 60)
    plate_y = h - 59.6
    cam = replace(cam, height_px=h, plate_y_px=plate_y)
    shift = math.tan(math.radians(cam.tilt_deg)) * plate_y  # x at the top minus x at the plate
    xs = (cam.axis_x_px, cam.axis_x_px + shift)
    if min(xs) < 30 or max(xs) > cam.width_px - 30:
        w = max(cam.width_px, int(math.ceil(abs(shift))) + 96)
        cam = replace(cam, width_px=w, axis_x_px=(w - shift) / 2)
    return cam


def register_args(parser) -> None:
    g = parser.add_argument_group("robustness matrix")
    g.add_argument("--matrix", choices=("yes", "no", "only"), default="yes",
                   help="run the robustness matrix (only: nothing else)")
    g.add_argument("--matrix-frames", type=int, default=150, help="frames per matrix video")
    g.add_argument("--matrix-cases", default="all",
                   help="comma-separated case names of either model, or 'all'")
    g.add_argument("--renderers", default="first,lab", help="first, lab or both (comma-separated)")
    g.add_argument("--beads", type=int, nargs="+", default=[6, 10])
    g.add_argument("--gammas", type=float, nargs="+", default=[2.7, 4.4])
    g.add_argument("--scales", default="given,measured",
                   help="given (camera.mm_per_px written), measured, or both")
    g.add_argument("--baseline-ref", default="main",
                   help="git revision whose analyser is the clean case's speed baseline "
                        "('none' to skip)")


def _truth_first(folder):
    import pandas as pd
    t = pd.read_parquet(Path(folder) / "truth.parquet")
    z = t[[c for c in t.columns if c.startswith("z") and c.endswith("_mm")]].to_numpy(float)
    return float(z.mean(axis=1).mean()), z


def _truth_times_first(folder) -> np.ndarray:
    """Mid-exposure times (s) of the written frames of a first-model rendering."""
    import pandas as pd
    return pd.read_parquet(Path(folder) / "truth.parquet")["t_s"].to_numpy(float)


def _score(res, h_true, rho_true, n_beads, rho_true_fn=None):
    """The case's figures: h_cm's error (% d), the density's L1 (the target's, on
    :func:`_l1_edges` against ``rho_true_fn(edges)``, the exposure-resolved truth; and the
    analyser's own bins of d/10 against ``rho_true``, the histogram of exposure-mean heights,
    ``l1_d10_over_n``, for reference)."""
    w = float(res.z_mm[1] - res.z_mm[0])
    fine = float(np.sum(np.abs(res.density_per_mm - rho_true)) * w / n_beads)
    return {"h_err_pct_d": 100.0 * (res.h_cm_mm - h_true) / D_MM,
            "l1_over_n": _l1(res, rho_true_fn, n_beads) if rho_true_fn is not None else fine,
            "l1_d10_over_n": fine,
            "all_found": res.beads_detected_fraction, "imputed": res.imputed_fraction,
            "cal_err_pct_d": 100.0 * res.h_cm_cal_err_mm / D_MM,
            "calibration_rough": bool(res.calibration_rough)}


def _calibration(res, true_mm_per_px: float) -> dict:
    """The case's scales against the true one: each measured scale's error and pull (None
    where it was not measured), and the scale used."""
    c = res.calibration
    out = {"scale_source": c.scale_source, "mm_per_px_true": float(true_mm_per_px)}
    for name, s, e in (("diameter", c.mm_per_px_diameter, c.mm_per_px_diameter_err),
                       ("gravity", c.mm_per_px_gravity, c.mm_per_px_gravity_err),
                       ("used", c.mm_per_px, c.mm_per_px_err)):
        ok = s is not None and np.isfinite(s)
        out[f"scale_{name}_err_pct"] = 100.0 * (s / true_mm_per_px - 1) if ok else None
        out[f"scale_{name}_pull"] = ((s - true_mm_per_px) / e if ok and e is not None
                                     and np.isfinite(e) and e > 0 else None)
    return out


EXPOSURE_SAMPLES = 32
"""Instants per exposure at which the truth's density samples the trajectory."""
L1_BIN_D = 0.5
"""Bin width of the matrix's density L1, in bead diameters (the same bins for the truth and
the analysis: the analyser's bins of d/10 merged five at a time).  On finer bins the L1 of a
150-frame video measures the truth's sampling, not the profile: each bin of d/10 holds a few
heights, so moving every height by 1 % of d (the h_cm target) moves the truth's own histogram
by 0.11-0.15 N, and a noise of 1 % d by 0.08-0.16 N (the clean first-model videos, N = 6 and
10, Gamma = 2.7 and 4.4); on bins of d/2 by 0.02-0.03 N."""


def _exposure_density(tr, t_start_s, exposure_s: float, edges) -> np.ndarray:
    """The true density (beads per mm) of the same frames: each written frame's beads spread
    over its exposure, the trajectory at :data:`EXPOSURE_SAMPLES` instants evenly over
    ``[t_start_s, t_start_s + exposure_s]``, unit mass a bead and frame."""
    k = (np.arange(EXPOSURE_SAMPLES) + 0.5) / EXPOSURE_SAMPLES
    ts = (np.asarray(t_start_s, float)[:, None] + k[None, :] * exposure_s).ravel()
    z = np.stack([np.interp(ts, tr.t_s, tr.z_m[:, i]) for i in range(tr.z_m.shape[1])], axis=1)
    counts = np.histogram(z.ravel() * 1e3, edges)[0]
    return counts / (ts.size * np.diff(edges))


def _l1_edges(res):
    """The L1's bins: the analyser's bins merged to about :data:`L1_BIN_D` diameters (the
    merged count of its bins, from the lowest edge)."""
    e = _edges(res)
    w = float(e[1] - e[0])
    k = max(1, int(round(L1_BIN_D * D_MM / w)))
    m = ((e.size - 1) // k) * k
    return e[:m + 1:k], k, m


def _l1(res, rho_true_fn, n_beads) -> float:
    """``integral |rho - rho_true| dz / N`` on the L1's bins (:func:`_l1_edges`)."""
    ek, k, m = _l1_edges(res)
    rho = res.density_per_mm[:m].reshape(-1, k).mean(axis=1)
    rho_t = rho_true_fn(ek)
    return float(np.sum(np.abs(rho - rho_t) * np.diff(ek)) / n_beads)


def _edges(res):
    w = float(res.z_mm[1] - res.z_mm[0])
    return np.r_[res.z_mm - w / 2, res.z_mm[-1] + w / 2]


def run_matrix(args, tmp: Path) -> dict:
    """Render and analyse every case; returns ``{"rows": [...], "speed": {...}}``."""
    from beadcol.fitting.sim_vision import sim_trajectory
    from beadcol.vision import analyse_run
    from beadcol.vision.synthetic import Trajectory, render_run
    renderers = [r.strip() for r in args.renderers.split(",") if r.strip()]
    scales = [s.strip() for s in args.scales.split(",") if s.strip()]
    want = None if args.matrix_cases == "all" else {c.strip() for c in args.matrix_cases.split(",")}
    first = _first_cases()
    lab_cases = ()
    if "lab" in renderers:
        try:
            from beadcol.vision.synthetic_lab import LAB_CASES, lab_case, render_lab_run
            lab_cases = LAB_CASES
        except ImportError:
            renderers = [r for r in renderers if r != "lab"]
    rng = np.random.default_rng(args.seed)
    rows = []
    nf = int(args.matrix_frames)
    jobs = []
    for n_beads in args.beads:
        for gamma in args.gammas:
            amp = gamma * 9.81 / (2 * math.pi * FREQ_HZ) ** 2 * 1e3
            tr, _, _ = sim_trajectory(nf + 5, fps=50.0, seed=int(rng.integers(1 << 31)),
                                      beads=n_beads, frequency_hz=FREQ_HZ, amplitude_mm=amp,
                                      diameter_mm=D_MM)
            for rend in renderers:
                names = list(first) if rend == "first" else list(lab_cases)
                for name in names:
                    if want is not None and name not in want:
                        continue
                    for sc in scales:
                        jobs.append((n_beads, gamma, amp, tr, rend, name, sc))
    tty = sys.stderr.isatty()
    try:
        from tqdm import tqdm
        it = tqdm(jobs, desc="matrix", unit="case", leave=False, disable=not tty)
    except ImportError:
        it = jobs

    def done(row):  # without a terminal, one line a case (a long run shows where it is)
        rows.append(row)
        if not tty:
            what = (f"REFUSED {row['refused']}" if row.get("refused") else
                    f"h {row['h_err_pct_d']:+.2f} % d, L1 {row['l1_over_n']:.3f} N, all "
                    f"{row['all_found']:.2f}")
            print(f"matrix {len(rows)}/{len(jobs)} {row['renderer']} {row['case']} "
                  f"N={row['beads']} Gamma={row['gamma']:g} {row['scale']}: {what}",
                  file=sys.stderr, flush=True)
    try:
        for n_beads, gamma, amp, tr, rend, name, sc in it:
            folder = tmp / f"m_{rend}_{name}_{n_beads}_{gamma:g}_{sc}"
            row = {"renderer": rend, "case": name, "beads": n_beads, "gamma": gamma, "scale": sc}
            given = sc == "given"
            crng = np.random.default_rng(int(rng.integers(1 << 31)))
            if rend == "first":
                cam, opt = first[name]
                cam = _tall_enough(cam, tr)
                drop = None
                if opt.get("drop"):
                    drop = np.flatnonzero(crng.random(nf) < opt["drop"])
                render_run(folder, Trajectory(tr.t_s, tr.z_m, tr.plate_z_m), cam,
                           bead_diameter_mm=D_MM, frequency_hz=FREQ_HZ, amplitude_mm=amp,
                           rng=crng, n_frames=nf, dropped_frames=drop, write_mm_per_px=given)
                h_true, zt = _truth_first(folder)
            else:
                n_t = int(np.searchsorted(tr.t_s, tr.t_s[0] + (nf + 1) / 50.0))
                truth = render_lab_run(folder, tr.t_s[:n_t], tr.z_m[:n_t], tr.plate_z_m[:n_t],
                                       bead_diameter_mm=D_MM, frequency_hz=FREQ_HZ,
                                       amplitude_mm=amp, nuisances=lab_case(name),
                                       write_mm_per_px=given, rng=crng, progress=False)
                h_true = truth.h_cm_mm()
            try:
                res = analyse_run(folder, setup_frames=min(100, nf))
            except Exception as exc:  # a refusal is a result of the matrix
                row.update(refused=str(exc).splitlines()[0][:160])
                done(row)
                shutil.rmtree(folder, ignore_errors=True)
                continue
            if rend == "first":
                rho_true = np.histogram(zt.ravel(), _edges(res))[0] / (zt.shape[0] * (
                    res.z_mm[1] - res.z_mm[0]))
                exp_s = cam.exposure_ms * 1e-3
                t_start = _truth_times_first(folder) - exp_s / 2
            else:
                rho_true = truth.density_per_mm(_edges(res))
                keep = ~truth.is_duplicate
                exp_s = truth.exposure_ms * 1e-3
                t_start = truth.exposure_start_s[keep]
                if not truth.nuisances.get("motion_blur", True):  # a snapshot at mid-exposure
                    t_start, exp_s = t_start + exp_s / 2, 0.0
            row.update(_score(res, h_true, rho_true, n_beads,
                              lambda e: _exposure_density(tr, t_start, exp_s, e)), refused=None)
            row.update(_calibration(res, cam.mm_per_px if rend == "first" else truth.mm_per_px))
            done(row)
            shutil.rmtree(folder, ignore_errors=True)
    except KeyboardInterrupt:  # the finished cases are reported
        print("interrupted: the cases finished so far", file=sys.stderr)
    out = {"rows": rows, "frames": nf}
    if args.baseline_ref != "none" and "first" in renderers:
        out["speed"] = _clean_speed(args, tmp)
    return out


def _baseline_package(ref: str):
    """The analyser of git revision ``ref`` as package ``_vision_baseline`` (or None, reason)."""
    import importlib
    import beadcol
    repo = Path(beadcol.__file__).resolve().parent.parent
    try:
        sha = subprocess.run(["git", "-C", str(repo), "rev-parse", ref], check=True,
                             capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError) as exc:
        return None, f"no git revision {ref!r} ({exc})"
    root = Path(tempfile.gettempdir()) / f"beadcol-vision-baseline-{sha[:12]}"
    pkg = root / "_vision_baseline"
    if not (pkg / "__init__.py").is_file():
        root.mkdir(parents=True, exist_ok=True)
        arch = subprocess.run(["git", "-C", str(repo), "archive", sha, "vision"], check=True,
                              capture_output=True).stdout
        import io
        import tarfile
        with tarfile.open(fileobj=io.BytesIO(arch)) as tf:
            tf.extractall(root / "x", filter="data")
        shutil.rmtree(pkg, ignore_errors=True)
        (root / "x" / "vision").rename(pkg)
        for f in pkg.glob("*.py"):
            f.write_text(f.read_text().replace("beadcol.vision", "_vision_baseline"))
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    return importlib.import_module("_vision_baseline"), sha[:12]


def _clean_speed(args, tmp: Path) -> dict:
    """Frames per second of the clean case (first model, MJPG, N = 10, the higher Gamma),
    this analyser against the baseline revision's, timed alternately (medians)."""
    from beadcol.fitting.sim_vision import sim_trajectory
    from beadcol.vision import analyse_run
    from beadcol.vision.synthetic import render_run
    base, info = _baseline_package(args.baseline_ref)
    if base is None:
        return {"error": info}
    cam = replace(_first_cases()["clean"][0], format="mjpg")
    nf = 300
    gamma = max(args.gammas)
    amp = gamma * 9.81 / (2 * math.pi * FREQ_HZ) ** 2 * 1e3
    tr, _, _ = sim_trajectory(nf + 5, fps=50.0, seed=args.seed, beads=10, frequency_hz=FREQ_HZ,
                              amplitude_mm=amp, diameter_mm=D_MM)
    folder = tmp / "speed_clean"
    render_run(folder, tr, _tall_enough(cam, tr), bead_diameter_mm=D_MM, frequency_hz=FREQ_HZ,
               amplitude_mm=amp, rng=np.random.default_rng(args.seed), n_frames=nf)
    base.analyse_run(folder)  # compiles or loads the baseline's kernels
    analyse_run(folder)
    tb, tn = [], []
    for _ in range(max(3, int(args.repeat))):
        t = time.perf_counter()
        base.analyse_run(folder)
        tb.append(time.perf_counter() - t)
        t = time.perf_counter()
        analyse_run(folder)
        tn.append(time.perf_counter() - t)
    fb, fn = nf / float(np.median(tb)), nf / float(np.median(tn))
    return {"baseline_ref": info, "frames": nf, "baseline_fps": fb, "fps": fn,
            "ratio": fn / fb, "repeats": len(tb)}


def report(m: dict) -> list:
    """The matrix as text: one row per case and setting, the two models side by side."""
    out = [f"[matrix]   {m['frames']} frames a video; h = h_cm error (% d), L1 = density L1 / N, "
           f"all = frames with all beads; targets |h| < 1, L1 < 0.1, none refused (* a case "
           f"missing a target, r one missing it with its calibration flagged rough)"]
    rows = m["rows"]
    key = {}
    for r in rows:
        key.setdefault((r["case"], r["beads"], r["gamma"], r["scale"]), {})[r["renderer"]] = r

    def cell(r):
        if r is None:
            return f"{'-':>24s}"
        if r.get("refused"):
            return f"{'REFUSED':>24s}"
        ok = abs(r["h_err_pct_d"]) < 1 and r["l1_over_n"] < 0.1
        mark = "  " if ok else (" r" if r.get("calibration_rough") else " *")
        return f"{r['h_err_pct_d']:+8.2f} {r['l1_over_n']:6.3f} {r['all_found']:5.2f}{mark}"

    out.append(f"  {'case':18s} {'N':>3s} {'Gamma':>5s} {'scale':8s} | {'first model: h   L1   all':>24s}"
               f" | {'second model: h   L1   all':>24s}")
    for (case, n, gm, sc), d in key.items():
        out.append(f"  {case:18s} {n:3d} {gm:5.2g} {sc:8s} | {cell(d.get('first'))} | "
                   f"{cell(d.get('lab'))}")
    for rend in ("first", "lab"):
        rr = [r for r in rows if r["renderer"] == rend]
        if not rr:
            continue
        ok = [r for r in rr if not r.get("refused")]
        h = np.array([abs(r["h_err_pct_d"]) for r in ok])
        l1 = np.array([r["l1_over_n"] for r in ok])
        out.append(f"  {rend}: {len(rr)} cases, refused {len(rr) - len(ok)}, |h| < 1 % d in "
                   f"{int(np.sum(h < 1))}, L1 < 0.1 N in {int(np.sum(l1 < 0.1))}, both in "
                   f"{int(np.sum((h < 1) & (l1 < 0.1)))} (* or r marks a case missing a target)")
        miss = [r for r in ok if abs(r["h_err_pct_d"]) >= 1]
        said = [r for r in miss if r.get("calibration_rough")
                and abs(r["h_err_pct_d"]) < 2 * r["cal_err_pct_d"]]
        out.append(f"    of the {len(miss)} missing the h_cm target, {len(said)} say so: flagged "
                   f"calibration_rough, the error within twice the quoted calibration error")
        for r in rr:
            if r.get("refused"):
                out.append(f"    refused {r['case']} N={r['beads']} Gamma={r['gamma']:g} "
                           f"{r['scale']}: {r['refused']}")
    s = m.get("speed")
    if s:
        if "error" in s:
            out.append(f"[speed]    clean case against the baseline: not measured ({s['error']})")
        else:
            out.append(f"[speed]    clean case (first model, MJPG, N = 10, {s['frames']} frames): "
                       f"{s['fps']:.0f} frames/s against {s['baseline_fps']:.0f} for revision "
                       f"{s['baseline_ref']}: {s['ratio']:.2f} x (medians of {s['repeats']}, "
                       f"alternated; target >= 0.67 x)")
    return out
