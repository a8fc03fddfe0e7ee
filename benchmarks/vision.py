"""``beadcol bench vision``: accuracy and speed of :mod:`vision` against ground truth and trackpy.

Renders reference videos with the forward model (seeded) into a temporary
folder and measures, in one process:

* localisation error (RMS along the column, px) against signal-to-noise, for the
  Gaussian fit, the centroid and trackpy (if installed), next to the Cramer--Rao
  bound of the forward model's noise (static dots, lossless video);
* h_cm error (mm and % of d) on reference runs (full and fast path);
* the scale from the bead diameter on ``--scale-videos`` simulated runs (diameter
  error in px and %, h_cm error in % of d), each a different simulation seed, with the
  coverage of h_cm's calibration error against the truth, the same trajectory filmed
  without a fiducial (the fallback zero) and the fast path at the true scale; beside it the
  scale from gravity (free flight) alone and the two combined, with and without a fiducial
  (the lab's g stated as the simulation's, 9.81 m/s^2);
* frames per second: bare decoding of the file (``cv2.VideoCapture.read``, BGR, the
  reference), the pipeline's own reader alone (grey; JPEG packets decoded straight to
  grey for MJPG), the full path (without and with writing the outputs), the fast path
  and trackpy's ``locate`` on the same frames, with the full path's per-stage times
  (medians of ``--repeat`` runs, all in one process).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np


def register_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=300, help="frames per reference video")
    parser.add_argument("--repeat", type=int, default=3, help="timing repetitions (median)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--no-trackpy", action="store_true", help="skip the trackpy comparison")
    parser.add_argument("--scale-videos", type=int, default=6,
                        help="simulated runs for the scale-from-diameter check (0: skip)")
    parser.add_argument("--scale-frames", type=int, default=None,
                        help="frames per run of the scale-from-diameter check (default --frames)")
    parser.add_argument("--scale-exposure-ms", type=float, default=None,
                        help="exposure of the scale-from-diameter check's runs (default the "
                             "reference camera's 1 ms; 0: no motion blur)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--stat-stretches", type=int, default=0,
                        help="run only the statistical error's study: this many 300-frame "
                             "stretches of one long simulation per column (0: skip)")
    from beadcol.benchmarks._vision_matrix import register_args as _matrix_args
    _matrix_args(parser)


from beadcol.common.constants import G_M_S2  # noqa: E402
from beadcol.fitting.sim_vision import REFERENCE, sim_trajectory  # noqa: E402


def _trajectory(rng, n_frames, fps=50.0):
    """The benchmark's trajectories: the simulation, seeded from ``rng``."""
    tr, _, _ = sim_trajectory(n_frames, fps=fps, seed=int(rng.integers(1 << 31)))
    return tr


LONG_TIME_FRAMES = 200_000


def _long_time_h_cm(seed: int, n_frames: int = LONG_TIME_FRAMES, fps: float = 50.0) -> dict:
    """The reference column's long-time mean h_cm (mm): one simulation ``n_frames / fps`` long.

    The same conditions as :func:`_trajectory`'s runs (``fitting.sim_vision.REFERENCE``), the
    bead heights sampled at the frame rate; the mean's own error is :func:`vision.profiles._sem`
    of the series.
    """
    from beadcol.sim import Observables, SimParams, simulate
    from beadcol.vision.profiles import _sem
    R = REFERENCE
    p = SimParams(beads=R["beads"], eps=R["eps"], eps_plate=R["eps_plate"],
                  frequency_hz=R["frequency_hz"], amplitude_m=R["amplitude_mm"] * 1e-3,
                  diameter_m=R["diameter_mm"] * 1e-3)
    t0 = 200.0 / p.frequency_hz
    r = simulate(p, periods=200.0 + n_frames / fps * p.frequency_hz, transient_periods=200.0,
                 seed=seed, observables=Observables(frame_rate_hz=fps, trajectory_start_s=t0))
    z = r.trajectory[[f"z{i + 1}_m" for i in range(R["beads"])]].to_numpy(float) * 1e3
    h = z.mean(axis=1)
    return {"h_cm_mm": float(h.mean()), "h_cm_err_mm": _sem(h), "frames": int(h.size)}


def _decode(path: Path) -> tuple[int, float]:
    import cv2
    cap = cv2.VideoCapture(str(path))
    n = 0
    t = time.perf_counter()
    while True:
        ok, _ = cap.read()
        if not ok:
            break
        n += 1
    dt = time.perf_counter() - t
    cap.release()
    return n, dt


def _trackpy_locate(frames, diameter, minmass):
    import warnings
    import trackpy as tp
    tp.quiet()
    warnings.filterwarnings("ignore", message="No maxima survived")
    out = []
    for f in frames:
        out.append(tp.locate(f, diameter, minmass=minmass, engine="numba"))
    return out


MIN_POOLED_GAPS = 50000


def _edge_fisher_bound(gaps_px, noise_px: float, n_distances: float) -> float:
    """Cramer--Rao bound (px) on the lower edge of the neighbour-distance distribution.

    The best any estimator of the edge could do from ``n_distances`` independent distances
    if it knew the exact shape of the true distribution above the edge -- the pooled true
    exposure-mean gaps ``gaps_px`` (px above d, from many simulated runs) -- and the
    Gaussian localisation noise ``noise_px`` of one distance: ``1 / sqrt(n I)``, ``I`` the
    Fisher information of a shift of the noise-smeared pooled distribution.  Real
    estimators know neither the shape nor the noise exactly, and distances of one frame
    and of consecutive frames are correlated, so they do worse.  The pooled histogram's
    sampling noise adds spurious structure, i.e. information, so the bound errs low (still
    a lower bound on the error); it is computed from at least ``MIN_POOLED_GAPS`` gaps
    (20 runs of 300 frames of the reference column: 0.017-0.018 px for each half of 40
    runs, 0.020 px for all 40).
    """
    g = np.asarray(gaps_px, float)
    g = g[np.isfinite(g)]
    if g.size < MIN_POOLED_GAPS:
        return float("nan")
    step = noise_px / 40
    lo, hi = g.min() - 8 * noise_px, g.max() + 8 * noise_px
    edges = np.arange(lo, hi + step, step)
    counts = np.histogram(g, edges)[0] / g.size
    u = np.arange(-8 * noise_px, 8 * noise_px + step / 2, step)
    ker = np.exp(-0.5 * (u / noise_px) ** 2) / (noise_px * math.sqrt(2 * math.pi))
    dker = -u / noise_px ** 2 * ker
    p = np.convolve(counts, ker, mode="same")
    dp = np.convolve(counts, dker, mode="same")
    ok = p > 1e-12 * p.max()
    info = float(np.sum(dp[ok] ** 2 / p[ok]) * step)
    return 1.0 / math.sqrt(n_distances * info) if info > 0 else float("nan")


def _match(py, px, ty, tx, tol=3.0):
    """Along-column errors of detections nearest each truth dot (within tol px)."""
    errs = []
    for y, x in zip(ty, tx):
        if len(py) == 0:
            continue
        d = np.hypot(py - y, px - x)
        i = int(np.argmin(d))
        if d[i] < tol:
            errs.append(py[i] - y)
    return errs


STAT_COLUMNS = ((10, 1.97), (10, 1.51), (6, 2.48))
"""The statistical error's study: (beads, amplitude in mm) at 21 Hz, d = 2.99 mm, eps = 0.92:
the reference column (Gamma = 3.5) and the matrix's N = 10, Gamma = 2.7 and N = 6, Gamma = 4.4."""


def _stat_error_study(n_stretches: int, stretch: int = 300, fps: float = 50.0,
                      seed: int = 7) -> list:
    """h_cm's statistical error on stretches of one long simulation per column.

    Each column is simulated for ``n_stretches * stretch`` frames (bead heights at the frame
    rate); each stretch's mean of the per-frame mean height is an h_cm, the whole series'
    mean the long-time mean.  Reported: the median quoted error over the spread of the
    stretches' means, the coverage (1 / 2 sigma), and the coverage with the correlation time
    known (the whole series' ``n var(mean) / var(h)`` of the stretches, with each stretch's
    own variance).
    """
    from beadcol.sim import Observables, SimParams, simulate
    from beadcol.vision.profiles import _sem
    rows = []
    for beads, amp in STAT_COLUMNS:
        p = SimParams(beads=beads, eps=0.92, eps_plate=1.0, frequency_hz=21.0,
                      amplitude_m=amp * 1e-3, diameter_m=2.99e-3)
        n = n_stretches * stretch
        t0 = 200.0 / p.frequency_hz
        r = simulate(p, periods=200.0 + n / fps * p.frequency_hz, transient_periods=200.0,
                     seed=seed, observables=Observables(frame_rate_hz=fps, trajectory_start_s=t0))
        z = r.trajectory[[f"z{i + 1}_m" for i in range(beads)]].to_numpy(float) * 1e3
        h = z.mean(axis=1)[:n]
        m = h.reshape(-1, stretch)
        means = m.mean(axis=1)
        se = np.array([_sem(x) for x in m])
        pull = np.abs(means - h.mean()) / se
        tau = stretch * float(np.mean((means - h.mean()) ** 2)) / float(np.var(h))
        se_k = np.sqrt(m.var(axis=1, ddof=1) * tau / stretch)
        pk = np.abs(means - h.mean()) / se_k
        spread = float(np.std(means, ddof=1))
        rows.append({"beads": beads, "gamma": amp * 1e-3 * (2 * math.pi * 21.0) ** 2 / G_M_S2,
                     "stretches": int(m.shape[0]), "frames": stretch,
                     "spread_mm": spread, "median_err_mm": float(np.median(se)),
                     "err_scatter": float(np.std(se) / np.mean(se)),
                     "cover_1": float(np.mean(pull < 1)), "cover_2": float(np.mean(pull < 2)),
                     "tau_frames": tau, "known_tau_cover_1": float(np.mean(pk < 1)),
                     "known_tau_cover_2": float(np.mean(pk < 2))})
    return rows


def _stat_report(rows) -> str:
    out = [f"[stat error] h_cm's statistical error on {rows[0]['stretches']} stretches of "
           f"{rows[0]['frames']} frames of one simulation per column (truth: its long-time mean)"]
    for x in rows:
        out.append(f"  N={x['beads']} Gamma={x['gamma']:.2f}: median error {x['median_err_mm']:.3f} "
                   f"mm / spread of the means {x['spread_mm']:.3f} mm = "
                   f"{x['median_err_mm'] / x['spread_mm']:.2f} (scatter {100 * x['err_scatter']:.0f} "
                   f"%), covers {x['cover_1']:.2f}/{x['cover_2']:.2f} within 1/2 sigma; with the "
                   f"correlation time known ({x['tau_frames']:.1f} frames) "
                   f"{x['known_tau_cover_1']:.2f}/{x['known_tau_cover_2']:.2f}")
    return "\n".join(out)


def run(args: argparse.Namespace) -> int:
    if getattr(args, "stat_stretches", 0) > 0:
        rows = _stat_error_study(int(args.stat_stretches))
        if args.json:
            from beadcol.fitting.cli import emit_json
            emit_json({"stat_error": rows})
        else:
            print(_stat_report(rows))
        return 0
    if getattr(args, "matrix", "no") == "only":
        return _run_matrix_only(args)
    return _run_all(args)


def _run_matrix_only(args) -> int:
    import shutil
    from beadcol.benchmarks._vision_matrix import report, run_matrix
    tmp = Path(tempfile.mkdtemp(prefix="bench_vision_matrix_"))
    try:
        m = run_matrix(args, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if args.json:
        from beadcol.fitting.cli import emit_json
        emit_json({"matrix": m})
    else:
        print("\n".join(report(m)))
    return 0


def _run_all(args: argparse.Namespace) -> int:
    import shutil
    import pandas as pd
    from beadcol.vision import analyse_run, decode_rate, detect_frame, find_column, open_video
    from beadcol.vision.profiles import _sem
    from beadcol.vision.synthetic import DEMO_CAMERA, crb_px, render_run

    rng = np.random.default_rng(args.seed)
    have_tp = False
    if not args.no_trackpy:
        try:
            import trackpy  # noqa: F401
            have_tp = True
        except ImportError:
            pass
    res: dict = {"machine": f"{platform.processor() or platform.machine()}, "
                            f"{os.cpu_count()} cores, Python {platform.python_version()}",
                 "frames": args.frames, "trackpy": have_tp}
    if args.no_trackpy:
        res["trackpy_why"] = "skipped (--no-trackpy)"
    tmp = Path(tempfile.mkdtemp(prefix="bench_vision_"))
    base = replace(DEMO_CAMERA, fiducial_offset_mm=5.0)

    # 1. localisation vs SNR: no motion blur (exposure 0), lossless, no hot pixels
    loc = []
    nf = min(args.frames, 120)
    for electrons in (600.0, 1500.0, 3000.0, 10000.0):
        cam = replace(base, exposure_ms=0.0, format="ffv1", dot_electrons=electrons,
                      fiducial_electrons=electrons, hot_pixels=0)
        folder = tmp / f"loc{int(electrons)}"
        render_run(folder, _trajectory(rng, nf), cam, bead_diameter_mm=2.99, frequency_hz=21.0,
                   amplitude_mm=1.97, rng=rng, n_frames=nf)
        truth = pd.read_parquet(folder / "truth.parquet")
        frames = list(open_video(folder / "video.avi"))
        row = {"dot_electrons": electrons, "crb_px": crb_px(cam, 20.0)}
        peak = electrons / (2 * math.pi * cam.psf_sigma_px ** 2)
        row["peak_snr"] = peak / math.sqrt(peak + cam.background_electrons + cam.read_noise_electrons ** 2)
        try:
            g = find_column(frames[:100], expected_dots=11)
        except Exception as exc:  # a miss is a result
            row["error"] = str(exc)
            loc.append(row)
            continue
        for method in ("gauss", "centroid"):
            errs, found = [], 0
            for k, f in enumerate(frames):
                det = detect_frame(f, g, method=method)
                ty = truth.loc[k, [f"y{i}_px" for i in range(1, 11)]].to_numpy(float)
                tx = truth.loc[k, [f"x{i}_px" for i in range(1, 11)]].to_numpy(float)
                e = _match(det.y_px, det.x_px, ty, tx)
                found += len(e)
                errs += e
            row[f"{method}_rms_px"] = float(np.sqrt(np.mean(np.square(errs)))) if errs else None
            row[f"{method}_found"] = found / (10 * len(frames))
        if have_tp:
            mm = 0.1 * electrons / cam.electrons_per_adu  # well below a dot's mass
            tpl = _trackpy_locate(frames, 7, mm)
            errs, found = [], 0
            for k, df in enumerate(tpl):
                ty = truth.loc[k, [f"y{i}_px" for i in range(1, 11)]].to_numpy(float)
                tx = truth.loc[k, [f"x{i}_px" for i in range(1, 11)]].to_numpy(float)
                e = _match(df.y.to_numpy(), df.x.to_numpy(), ty, tx)
                found += len(e)
                errs += e
            row["trackpy_rms_px"] = float(np.sqrt(np.mean(np.square(errs)))) if errs else None
            row["trackpy_found"] = found / (10 * len(frames))
        loc.append(row)
    res["localisation"] = loc

    # 2. h_cm on reference runs (the demo's camera: MJPG, 1 ms, tilt, glare, hot pixels)
    href = []
    for name, kw in (("scale given", {}), ("scale measured", {"write_mm_per_px": False}),
                     ("no fiducial, scale given", {"camera": replace(base, fiducial_offset_mm=None)})):
        cam = kw.pop("camera", base)
        folder = tmp / ("h_" + name.replace(" ", "_").replace(",", ""))
        info = render_run(folder, _trajectory(rng, args.frames), cam, bead_diameter_mm=2.99,
                          frequency_hz=21.0, amplitude_mm=1.97, rng=rng, n_frames=args.frames, **kw)
        full = analyse_run(folder)
        fast = analyse_run(folder, fast=True)
        href.append({"case": name, "h_cm_true_mm": info["h_cm_mm"], "h_cm_mm": full.h_cm_mm,
                     "h_cm_err_mm": full.h_cm_err_mm,
                     "error_pct_d": 100 * (full.h_cm_mm - info["h_cm_mm"]) / 2.99,
                     "fast_h_cm_mm": fast.h_cm_mm,
                     "fast_error_pct_d": 100 * (fast.h_cm_mm - info["h_cm_mm"]) / 2.99,
                     # the projection alone: the fast profile with the full path's calibration
                     "projection_error_pct_d": 100 * (full.fast_h_cm_mm - info["h_cm_mm"]) / 2.99,
                     "fast_vs_full_l1": full.fast_vs_full_l1,
                     "detected": full.beads_detected_fraction})
    res["h_cm"] = href

    # 3. the scale from the bead diameter on several simulated runs (different seeds)
    scale_rows = []
    pooled_gaps, pooled_err = [], []
    from beadcol.common.runfolder import read_experiment
    n_scale = args.scale_frames or args.frames
    cam_s = base if args.scale_exposure_ms is None else replace(
        base, exposure_ms=float(args.scale_exposure_ms))
    res["scale_frames"] = n_scale
    res["scale_exposure_ms"] = cam_s.exposure_ms
    for j in range(max(0, args.scale_videos)):
        folder = tmp / f"scale{j}"
        traj = _trajectory(rng, n_scale)
        info = render_run(folder, traj, cam_s, bead_diameter_mm=2.99,
                          frequency_hz=21.0, amplitude_mm=1.97, rng=rng, n_frames=n_scale,
                          write_mm_per_px=False)
        # the lab states its g: the simulation's (the default would add its 0.15 % as the lab's)
        exp = replace(read_experiment(folder), gravity_m_s2=G_M_S2)
        r = analyse_run(exp)  # the diameter's and the gravity's scales combined
        c = r.calibration
        # each scale alone: the same run analysed at it (the zero placed with it)
        r_d = analyse_run(replace(exp, mm_per_px=c.mm_per_px_diameter))
        r_g = analyse_run(replace(exp, mm_per_px=c.mm_per_px_gravity)) \
            if c.mm_per_px_gravity is not None else None
        # the same run analysed at the true scale: what the scale alone costs
        exp_true = replace(read_experiment(folder), mm_per_px=base.mm_per_px)
        r_true = analyse_run(exp_true)
        r_fast = analyse_run(exp_true, fast=True)
        # the fast path calibrating itself: its gravity scale has fewer triples
        c_f = analyse_run(exp, fast=True).calibration
        # the same trajectory filmed without a fiducial, the scale given: the fallback zero
        nofid = tmp / f"scale{j}_nofid"
        info_n = render_run(nofid, traj, replace(cam_s, fiducial_offset_mm=None),
                            bead_diameter_mm=2.99, frequency_hz=21.0, amplitude_mm=1.97, rng=rng,
                            n_frames=n_scale)
        r_n = analyse_run(nofid)
        # and without the scale given: the diameter's and the gravity's combined, fallback zero
        r_nc = analyse_run(replace(read_experiment(nofid), mm_per_px=None, gravity_m_s2=G_M_S2))
        # and at the diameter's scale alone, fallback zero
        c_nc = r_nc.calibration
        r_nd = analyse_run(replace(read_experiment(nofid), mm_per_px=c_nc.mm_per_px_diameter,
                                   gravity_m_s2=G_M_S2))
        shutil.rmtree(nofid, ignore_errors=True)
        d_true = 2.99 / base.mm_per_px
        d_px = r.calibration.scale_fit.diameter_px

        def pull(res, s, e, h_true=info["h_cm_mm"]):  # h_cm - truth in its calibration error at s
            cal = math.hypot(res.calibration.zero_err_mm,
                             (res.h_cm_mm - res.calibration.scale_pivot_mm) * e / s)
            return (res.h_cm_mm - h_true) / cal
        truth = pd.read_parquet(folder / "truth.parquet")
        zt = truth[[f"z{i}_mm" for i in range(1, 11)]].to_numpy(float)
        gaps = np.sort(np.diff(zt, axis=1).ravel()) / base.mm_per_px - d_true
        # the measured distances (px: independent of the scale) against the true ones
        zm = r.heights[[f"z{i}_mm" for i in range(1, 11)]].to_numpy(float)
        good = np.isfinite(zm).all(axis=1)
        d_err = (np.diff(zm[good], axis=1) / r.mm_per_px
                 - np.diff(zt[good], axis=1) / base.mm_per_px).ravel()
        pooled_gaps.append(gaps)
        pooled_err.append(d_err)
        noise_true = float(np.std(d_err))
        scale_rows.append({"diameter_px": d_px, "diameter_true_px": d_true,
                           "diameter_err_pct": 100 * (d_px - d_true) / d_true,
                           "diameter_err_px": d_px - d_true,
                           "diameter_stat_err_px": r.calibration.scale_fit.diameter_err_px,
                           # the exposure-mean distances of the truth: how far above d they start
                           "true_min_gap_px": float(gaps[0]),
                           "true_gap_q01_px": float(np.quantile(gaps, 0.01)),
                           # true distances within one distance-noise of d, and that noise
                           "true_near_edge": int(np.sum(gaps < noise_true)),
                           "distance_noise_px": noise_true,
                           "distance_bias_near_px": float(np.mean(d_err[(np.diff(
                               zt[good], axis=1).ravel() / base.mm_per_px - d_true) < 0.5])),
                           "distance_noise_assumed_px": float(r.calibration.scale_fit.noise_px),
                           "distances": int(d_err.size),
                           "h_cm_error_pct_d": 100 * (r_d.h_cm_mm - info["h_cm_mm"]) / 2.99,
                           "scale_source": c.scale_source,
                           "scale_diameter_err_pct": 100 * (c.mm_per_px_diameter / base.mm_per_px
                                                            - 1),
                           "scale_diameter_pull": (c.mm_per_px_diameter - base.mm_per_px)
                           / c.mm_per_px_diameter_err,
                           "gravity_ok": r_g is not None,
                           "gravity_message": c.gravity_fit.message,
                           "gravity_free_triples": c.gravity_fit.free_triples,
                           "scale_gravity_err_pct": 100 * (c.mm_per_px_gravity / base.mm_per_px
                                                           - 1) if r_g else None,
                           "scale_gravity_stat_pct": 100 * c.mm_per_px_gravity_err
                           / c.mm_per_px_gravity if r_g else None,
                           "scale_gravity_pull": (c.mm_per_px_gravity - base.mm_per_px)
                           / c.mm_per_px_gravity_err if r_g else None,
                           "h_cm_error_pct_d_gravity": 100 * (r_g.h_cm_mm - info["h_cm_mm"]) / 2.99
                           if r_g else None,
                           "cal_pull_gravity": pull(r_g, c.mm_per_px_gravity,
                                                    c.mm_per_px_gravity_err) if r_g else None,
                           "scale_combined_err_pct": 100 * (c.mm_per_px / base.mm_per_px - 1),
                           "scale_combined_pull": (c.mm_per_px - base.mm_per_px) / c.mm_per_px_err,
                           "h_cm_error_pct_d_combined": 100 * (r.h_cm_mm - info["h_cm_mm"]) / 2.99,
                           "cal_pull_combined": (r.h_cm_mm - info["h_cm_mm"]) / r.h_cm_cal_err_mm,
                           "nofid_combined_error_pct_d":
                               100 * (r_nc.h_cm_mm - info_n["h_cm_mm"]) / 2.99,
                           "nofid_combined_cal_pull":
                               (r_nc.h_cm_mm - info_n["h_cm_mm"]) / r_nc.h_cm_cal_err_mm,
                           "nofid_combined_source": r_nc.calibration.scale_source,
                           "nofid_diameter_error_pct_d":
                               100 * (r_nd.h_cm_mm - info_n["h_cm_mm"]) / 2.99,
                           "nofid_diameter_cal_pull": pull(r_nd, c_nc.mm_per_px_diameter,
                                                           c_nc.mm_per_px_diameter_err,
                                                           info_n["h_cm_mm"]),
                           "true_scale_cal_pull":
                               (r_true.h_cm_mm - info["h_cm_mm"]) / r_true.h_cm_cal_err_mm,
                           "h_cm_error_pct_d_true_scale":
                               100 * (r_true.h_cm_mm - info["h_cm_mm"]) / 2.99,
                           # the calibration error against the truth of the same frames
                           "h_cm_cal_err_mm": r.h_cm_cal_err_mm,  # combined
                           "cal_pull": pull(r_d, c.mm_per_px_diameter, c.mm_per_px_diameter_err),
                           "h_cm_stat_err_mm": r.h_cm_stat_err_mm,
                           # the same error read from the true per-frame heights of these frames
                           "h_cm_stat_err_true_series_mm": _sem(zt.mean(axis=1)),
                           "h_cm_true_mm": info["h_cm_mm"],
                           "fast_gravity_ok": c_f.mm_per_px_gravity is not None,
                           "fast_scale_gravity_err_pct": 100 * (c_f.mm_per_px_gravity
                                                                / base.mm_per_px - 1)
                           if c_f.mm_per_px_gravity is not None else None,
                           "fast_scale_source": c_f.scale_source,
                           "fast_error_pct_d_true_scale":
                               100 * (r_fast.h_cm_mm - info["h_cm_mm"]) / 2.99,
                           "nofid_error_pct_d": 100 * (r_n.h_cm_mm - info_n["h_cm_mm"]) / 2.99,
                           "nofid_cal_pull": (r_n.h_cm_mm - info_n["h_cm_mm"]) / r_n.h_cm_cal_err_mm})
        shutil.rmtree(folder, ignore_errors=True)
        print(f"scale run {j + 1}/{args.scale_videos}: h_cm error "
              f"{scale_rows[-1]['h_cm_error_pct_d_combined']:+.2f} % d", file=sys.stderr,
              flush=True)
    res["scale_from_diameter"] = scale_rows
    if scale_rows:
        # the information in the distances: the edge's Cramer--Rao bound for one video, with
        # the true distribution's shape (pooled over the runs) and the true noise known
        g_all, e_all = np.concatenate(pooled_gaps), np.concatenate(pooled_err)
        noise = float(np.std(e_all))
        n_dist = float(np.mean([x["distances"] for x in scale_rows]))
        crb = _edge_fisher_bound(g_all, noise, n_dist)
        d_true = 2.99 / base.mm_per_px
        lever = float(np.mean([x["h_cm_true_mm"] for x in scale_rows])) + base.fiducial_offset_mm
        res["long_time"] = _long_time_h_cm(10_000 + args.seed)  # its own seed: rng stays as it was
        res["scale_edge_bound"] = {
            "distance_noise_px": noise, "distances_per_video": n_dist,
            "true_gap_fraction_below": {str(v): float(np.mean(g_all < v))
                                        for v in (0.02, 0.05, 0.1, 0.2)},
            "edge_crb_px": crb, "edge_crb_pct": 100 * crb / d_true,
            "h_cm_floor_pct_d": 100 * crb / d_true * lever / 2.99,
            "lever_mm": lever}

    # 4. speed on the reference MJPG video
    folder = tmp / "h_scale_given"
    video = folder / "video.avi"
    frames = list(open_video(video))
    dec, grey, full_t, out_t, fast_t, tp_t, stages = [], [], [], [], [], [], []
    for _ in range(max(1, args.repeat)):
        n, dt = _decode(video)
        dec.append(n / dt)
        ng, dtg = decode_rate(video)
        grey.append(ng / dtg)
        t = time.perf_counter()
        r = analyse_run(folder, overlay=False)
        full_t.append(n / (time.perf_counter() - t))
        stages.append(r.timings_s)
        t = time.perf_counter()
        analyse_run(folder, out_dir=tmp / "out", overlay=True)
        out_t.append(n / (time.perf_counter() - t))
        t = time.perf_counter()
        analyse_run(folder, fast=True, overlay=False)
        fast_t.append(n / (time.perf_counter() - t))
        if have_tp:
            sub = frames[:50]
            t = time.perf_counter()
            _trackpy_locate(sub, 7, 0.1 * base.dot_electrons / base.electrons_per_adu)
            tp_t.append(len(sub) / (time.perf_counter() - t))
    # steady state: a 10x longer video, where the fixed cost (setup, calibration) is amortised
    long = tmp / "long"
    render_run(long, _trajectory(rng, 10 * args.frames), base, bead_diameter_mm=2.99,
               frequency_hz=21.0, amplitude_mm=1.97, rng=rng, n_frames=10 * args.frames)
    ldec, lgrey, lfull, lfast = [], [], [], []
    for _ in range(max(1, args.repeat)):
        n, dt = _decode(long / "video.avi")
        ldec.append(n / dt)
        ng, dtg = decode_rate(long / "video.avi")
        lgrey.append(ng / dtg)
        t = time.perf_counter()
        analyse_run(long, overlay=False)
        lfull.append(n / (time.perf_counter() - t))
        t = time.perf_counter()
        analyse_run(long, fast=True, overlay=False)
        lfast.append(n / (time.perf_counter() - t))
    med = lambda v: float(np.median(v))  # noqa: E731
    L = res["speed_long_fps"] = {"frames": n, "decode": med(ldec), "decode_grey": med(lgrey),
                                 "full": med(lfull), "fast": med(lfast)}
    L["full_over_decode"] = L["full"] / L["decode"]
    L["full_over_decode_grey"] = L["full"] / L["decode_grey"]
    S = res["speed_fps"] = {"decode": med(dec), "decode_grey": med(grey), "full": med(full_t),
                            "full_with_outputs": med(out_t), "fast": med(fast_t),
                            "trackpy_locate": med(tp_t) if tp_t else None}
    S["full_over_decode"] = S["full"] / S["decode"]
    S["full_over_decode_grey"] = S["full"] / S["decode_grey"]
    S["full_with_outputs_over_decode"] = S["full_with_outputs"] / S["decode"]
    if S["trackpy_locate"]:
        S["full_over_trackpy"] = S["full"] / S["trackpy_locate"]
    S["stages_ms"] = {k: 1e3 * med([st.get(k, 0.0) for st in stages]) for k in stages[0]}
    if args.matrix == "yes":
        from beadcol.benchmarks._vision_matrix import run_matrix
        res["matrix"] = run_matrix(args, tmp)
    shutil.rmtree(tmp, ignore_errors=True)
    if args.json:
        from beadcol.fitting.cli import emit_json
        emit_json(res)
    else:
        text = _report(res)
        if "matrix" in res:
            from beadcol.benchmarks._vision_matrix import report
            text += "\n" + "\n".join(report(res["matrix"]))
        print(text)
    return 0


def _report(r: dict) -> str:
    out = [f"[machine]  {r['machine']}; {r['frames']} frames per reference video; "
           f"trackpy {'yes' if r['trackpy'] else r.get('trackpy_why', 'not installed')}",
           "[localisation] RMS error along the column (px), static dots, lossless video",
           "  e-/dot  peakSNR   CRB    gauss  (x CRB)  centroid  trackpy  found(g/c/tp)"]
    for row in r["localisation"]:
        if "error" in row:
            out.append(f"  {row['dot_electrons']:6.0f}  {row['peak_snr']:6.1f}  "
                       f"{row['crb_px']:.4f}  MISS: {row['error']}")
            continue
        g, c, t = row.get("gauss_rms_px"), row.get("centroid_rms_px"), row.get("trackpy_rms_px")
        f = lambda v: f"{v:.4f}" if v is not None else "  -   "  # noqa: E731
        out.append(f"  {row['dot_electrons']:6.0f}  {row['peak_snr']:6.1f}  {row['crb_px']:.4f}  "
                   f"{f(g)}  ({g / row['crb_px']:.2f})  {f(c)}    {f(t)}   "
                   f"{row.get('gauss_found', 0):.2f}/{row.get('centroid_found', 0):.2f}/"
                   f"{row.get('trackpy_found', 0) if t is not None else 0:.2f}")
    out.append("[h_cm]     reference runs (MJPG, 1 ms exposure, tilt 2 deg, glare, hot pixels)")
    for h in r["h_cm"]:
        out.append(f"  {h['case']:26s} true {h['h_cm_true_mm']:.3f}  full {h['h_cm_mm']:.3f} "
                   f"({h['error_pct_d']:+.2f} % d)  fast {h['fast_h_cm_mm']:.3f} "
                   f"({h['fast_error_pct_d']:+.2f} % d; projection with the full calibration "
                   f"{h['projection_error_pct_d']:+.2f} % d)  L1 fast/full {h['fast_vs_full_l1']:.3f}")
    if r.get("scale_from_diameter"):
        rows = r["scale_from_diameter"]
        out.append(f"[scale]    from the bead diameter, {len(rows)} simulated runs of "
                   f"{r['scale_frames']} frames, {r['scale_exposure_ms']:g} ms exposures (true d = "
                   f"{rows[0]['diameter_true_px']:.3f} px)")
        for x in rows:
            out.append(f"  d {x['diameter_px']:.3f} px ({x['diameter_err_pct']:+.2f} %, stat +-"
                       f"{x['diameter_stat_err_px']:.3f} px; true distances start "
                       f"{x['true_min_gap_px']:+.3f} px above d, 1 % quantile "
                       f"{x['true_gap_q01_px']:+.3f})  h_cm {x['h_cm_error_pct_d']:+.2f} % d"
                       f"  (at the true scale {x['h_cm_error_pct_d_true_scale']:+.2f} % d)")
        e = np.array([x["diameter_err_pct"] for x in rows])
        ep = np.array([x["diameter_err_px"] for x in rows])
        h = np.array([x["h_cm_error_pct_d"] for x in rows])
        out.append(f"  diameter error mean {e.mean():+.2f} %, rms {np.sqrt(np.mean(e ** 2)):.2f} % "
                   f"({ep.mean():+.4f} / {np.sqrt(np.mean(ep ** 2)):.4f} px);"
                   f" h_cm error rms {np.sqrt(np.mean(h ** 2)):.2f} % d, within 1 % d in "
                   f"{int(np.sum(np.abs(h) < 1))}/{h.size}")
        b = r.get("scale_edge_bound")
        if b:
            fr = b["true_gap_fraction_below"]
            out.append(f"  the edge's information ({b['distances_per_video']:.0f} distances a "
                       f"video): true exposure-mean "
                       f"distances within 0.02/0.05/0.1/0.2 px of d: "
                       f"{100 * fr['0.02']:.2f}/{100 * fr['0.05']:.2f}/{100 * fr['0.1']:.2f}/"
                       f"{100 * fr['0.2']:.2f} %; distance noise {b['distance_noise_px']:.4f} px "
                       f"(the fit assumes {rows[0]['distance_noise_assumed_px']:.4f}), mean "
                       f"distance error within 0.5 px of contact "
                       f"{np.mean([x['distance_bias_near_px'] for x in rows]):+.4f} px")
            if np.isfinite(b["edge_crb_px"]):
                out.append(f"  Cramer-Rao bound of the edge with the true shape and noise known: "
                           f"{b['edge_crb_px']:.4f} px ({b['edge_crb_pct']:.3f} %), i.e. h_cm "
                           f"(lever {b['lever_mm']:.1f} mm from the pivot) at best "
                           f"{b['h_cm_floor_pct_d']:.2f} % d rms")
            else:
                out.append(f"  Cramer-Rao bound of the edge: needs >= {MIN_POOLED_GAPS} pooled "
                           f"true distances (e.g. --scale-videos 20)")
        cp = np.abs([x["cal_pull"] for x in rows])
        npull = np.abs([x["nofid_cal_pull"] for x in rows])
        ne = np.array([x["nofid_error_pct_d"] for x in rows])
        fe = np.array([x["fast_error_pct_d_true_scale"] for x in rows])
        ht = np.array([x["h_cm_true_mm"] for x in rows])
        st = np.array([x["h_cm_stat_err_mm"] for x in rows])
        out.append(f"  calibration error of h_cm covers the truth of the same frames within 1/2 "
                   f"sigma: scale from the diameter {np.mean(cp < 1):.2f}/{np.mean(cp < 2):.2f}; "
                   f"no fiducial, scale given {np.mean(npull < 1):.2f}/{np.mean(npull < 2):.2f} "
                   f"(its h_cm error mean {ne.mean():+.2f}, rms {np.sqrt(np.mean(ne ** 2)):.2f} % d)")
        if all("nofid_diameter_cal_pull" in x for x in rows):
            nd = np.array([x["nofid_diameter_error_pct_d"] for x in rows])
            ndp = np.abs([x["nofid_diameter_cal_pull"] for x in rows])
            tp = np.abs([x["true_scale_cal_pull"] for x in rows])
            te = np.array([x["h_cm_error_pct_d_true_scale"] for x in rows])
            out.append(f"  no fiducial, scale from the diameter alone: h_cm error mean "
                       f"{nd.mean():+.2f}, rms {np.sqrt(np.mean(nd ** 2)):.2f} % d, calibration "
                       f"error covers {np.mean(ndp < 1):.2f}/{np.mean(ndp < 2):.2f}; scale "
                       f"given, fiducial: h_cm error mean {te.mean():+.2f}, rms "
                       f"{np.sqrt(np.mean(te ** 2)):.2f} % d, covers {np.mean(tp < 1):.2f}/"
                       f"{np.mean(tp < 2):.2f}")
        if ht.size >= 3:
            lt = r.get("long_time")
            h_lt = lt["h_cm_mm"] if lt else ht.mean()
            lt_name = (f"the long-time mean {h_lt:.3f} +- {lt['h_cm_err_mm']:.3f} mm "
                       f"({lt['frames']} frames simulated)" if lt else "the mean of the runs' truths")
            out.append(f"  statistical error of h_cm: median {np.median(st):.3f} mm against the "
                       f"spread of the runs' true time averages {np.std(ht, ddof=1):.3f} mm")
            spull = np.abs(ht - h_lt) / st
            out.append(f"  statistical error covers {lt_name} with the runs' true time averages "
                       f"within 1/2 sigma: {np.mean(spull < 1):.2f}/{np.mean(spull < 2):.2f}")
            if all("h_cm_stat_err_true_series_mm" in x for x in rows):
                stt = np.array([x["h_cm_stat_err_true_series_mm"] for x in rows])
                tpl = np.abs(ht - h_lt) / stt
                out.append(f"  the same error read from the true heights of the same frames: median "
                           f"{np.median(stt):.3f} mm, covers {np.mean(tpl < 1):.2f}/"
                           f"{np.mean(tpl < 2):.2f}; measured / true median "
                           f"{np.median(st / stt):.3f}")
            hc_mm = ht + 2.99e-2 * np.array([x["h_cm_error_pct_d_combined"] for x in rows])
            tot = np.hypot(st, [x["h_cm_cal_err_mm"] for x in rows])
            tpull = np.abs(hc_mm - h_lt) / tot
            out.append(f"  total error (scale measured, fiducial) covers it within 1/2 sigma: "
                       f"{np.mean(tpull < 1):.2f}/{np.mean(tpull < 2):.2f}")
        out.append(f"  fast path, scale given: h_cm error mean {fe.mean():+.2f}, rms "
                   f"{np.sqrt(np.mean(fe ** 2)):.2f} % d")
        out += _gravity_rows(rows)
    s = r["speed_fps"]
    out.append(f"[speed]    median frames/s: decode {s['decode']:.0f} (grey reader "
               f"{s['decode_grey']:.0f}), full {s['full']:.0f} ({s['full_over_decode']:.2f} x decode, "
               f"{s['full_over_decode_grey']:.2f} x grey reader), with outputs "
               f"{s['full_with_outputs']:.0f}, fast {s['fast']:.0f}, trackpy locate "
               + (f"{s['trackpy_locate']:.1f} (full = {s['full_over_trackpy']:.1f} x trackpy)"
                  if s.get("trackpy_locate") else "-"))
    out.append("           full path stages (ms): " + ", ".join(
        f"{k} {v:.1f}" for k, v in s["stages_ms"].items()))
    L = r["speed_long_fps"]
    out.append(f"[speed]    {L['frames']}-frame video: decode {L['decode']:.0f} (grey reader "
               f"{L['decode_grey']:.0f}), full {L['full']:.0f} ({L['full_over_decode']:.2f} x decode, "
               f"{L['full_over_decode_grey']:.2f} x grey reader), fast {L['fast']:.0f}")
    return "\n".join(out)


def _gravity_rows(rows) -> list:
    """The report's rows of the scale from gravity and of the combination, beside the diameter's."""
    def stats(key):
        v = np.array([x[key] for x in rows if x.get(key) is not None], float)
        return v

    def cov(key):
        a = np.abs(stats(key))
        return f"{np.mean(a < 1):.2f}/{np.mean(a < 2):.2f}" if a.size else "-"

    out = []
    sd = stats("scale_diameter_err_pct")
    out.append(f"  scale from the diameter: error mean {sd.mean():+.3f} %, rms "
               f"{np.sqrt(np.mean(sd ** 2)):.3f} %, its error covers {cov('scale_diameter_pull')} "
               f"within 1/2 sigma")
    ok = [x for x in rows if x["gravity_ok"]]
    out.append(f"[scale]    from gravity (free flight; g = 9.81 m/s^2 stated, the simulation's): "
               f"found in {len(ok)}/{len(rows)} runs")
    for x in rows:
        if not x["gravity_ok"]:
            out.append(f"  not found: {x['gravity_message']}")
    if ok:
        sg, st, hg = (stats(k) for k in ("scale_gravity_err_pct", "scale_gravity_stat_pct",
                                         "h_cm_error_pct_d_gravity"))
        ft = stats("gravity_free_triples")
        out.append(f"  scale error mean {sg.mean():+.3f} %, rms {np.sqrt(np.mean(sg ** 2)):.3f} % "
                   f"(quoted median {np.median(st):.3f} %; covers {cov('scale_gravity_pull')} "
                   f"within 1/2 sigma; {np.median(ft):.0f} free-flight triples a run); h_cm "
                   f"error rms {np.sqrt(np.mean(hg ** 2)):.2f} % d, within 1 % d in "
                   f"{int(np.sum(np.abs(hg) < 1))}/{hg.size}, calibration error covers "
                   f"{cov('cal_pull_gravity')}")
    fg = stats("fast_scale_gravity_err_pct")
    if any("fast_gravity_ok" in x for x in rows):
        out.append(f"  fast path calibrating itself: gravity found in "
                   f"{sum(bool(x.get('fast_gravity_ok')) for x in rows)}/{len(rows)} runs"
                   + (f", scale error rms {np.sqrt(np.mean(fg ** 2)):.3f} %" if fg.size else ""))
    sc, hc = stats("scale_combined_err_pct"), stats("h_cm_error_pct_d_combined")
    nc = stats("nofid_combined_error_pct_d")
    srcs = sorted({x["scale_source"] for x in rows})
    out.append(f"[scale]    combined (inverse variance; used: {', '.join(srcs)}): scale error mean "
               f"{sc.mean():+.3f} %, rms {np.sqrt(np.mean(sc ** 2)):.3f} % (covers "
               f"{cov('scale_combined_pull')}); h_cm error mean {hc.mean():+.2f}, rms "
               f"{np.sqrt(np.mean(hc ** 2)):.2f} % d, within 1 % d in "
               f"{int(np.sum(np.abs(hc) < 1))}/{hc.size}, calibration error covers "
               f"{cov('cal_pull_combined')}")
    out.append(f"  no fiducial, combined: h_cm error mean {nc.mean():+.2f}, rms "
               f"{np.sqrt(np.mean(nc ** 2)):.2f} % d, within 1 % d in "
               f"{int(np.sum(np.abs(nc) < 1))}/{nc.size}, calibration error covers "
               f"{cov('nofid_combined_cal_pull')}")
    return out
