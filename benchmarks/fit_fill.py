"""``beadcol bench fit --fill-videos N``: the video summaries with beads missing, against the truth.

A frame in which vision did not find every bead enters the fit's video summaries with the
missing heights drawn from vision's fill-in (:mod:`beadcol.fitting.observed`).  This part
renders N videos with the second forward model (:mod:`beadcol.vision.synthetic_lab`, case
``--fill-case``, default ``all``: glare that hides stretches of the column, bead bodies,
reflections, ...) from fresh simulations at eps uniform in [0.91, 0.96], eps_plate 0.95,
analyses each with the vision pipeline, and prints, per video and over all of them, the
summaries (mean height ``h`` and bead counts in six bins at the truth's quantiles) of the
complete frames alone and of the frames filled in, less those of the true heights of the
same frames.
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np


def register_args(p) -> None:
    """The options of this part (added to ``beadcol bench fit``)."""
    p.add_argument("--fill-videos", type=int, default=0, metavar="N",
                   help="run only the missing-beads part: N lab-model videos, their summaries "
                        "from the complete frames and from the filled-in frames against the "
                        "truth (default 0: not run)")
    p.add_argument("--fill-case", default="all", metavar="CASE",
                   help="the lab model's nuisances of --fill-videos (default all)")


def one_video(seed: int, case: str = "all", n_frames: int = 300) -> dict:
    """Render, analyse and compare one video; ``seed`` fixes the truth, simulation and render."""
    from beadcol.common.errors import InputError
    from beadcol.fitting.sim_vision import REFERENCE, sim_trajectory
    from beadcol.fitting.summaries import VideoSummaryDef, video_bins, video_frame_summaries
    from beadcol.vision import analyse_run
    from beadcol.vision.synthetic_lab import lab_case, render_lab_run
    fps = 50.0
    eps = 0.91 + 0.05 * np.random.default_rng(seed).random()
    with tempfile.TemporaryDirectory(prefix="beadcol-fill-") as tmp:
        folder = Path(tmp) / "run"
        tr, _, _ = sim_trajectory(n_frames, fps=fps, seed=1000 + seed, eps=eps, eps_plate=0.95)
        n_t = int(np.searchsorted(tr.t_s, tr.t_s[0] + (n_frames + 1) / fps))
        truth = render_lab_run(folder, tr.t_s[:n_t], tr.z_m[:n_t], tr.plate_z_m[:n_t],
                               bead_diameter_mm=REFERENCE["diameter_mm"],
                               frequency_hz=REFERENCE["frequency_hz"],
                               amplitude_mm=REFERENCE["amplitude_mm"], nuisances=lab_case(case),
                               rng=np.random.default_rng(seed), progress=False)
        try:
            res = analyse_run(folder, out_dir=None, progress=False, overlay=False)
        except InputError as exc:
            return {"seed": seed, "eps": eps, "error": str(exc)}
    h = res.to_frame()
    cols = [f"z{i + 1}_mm" for i in range(res.beads)]
    complete = np.array(h[cols].to_numpy(float), copy=True)
    complete[(h["status"] != "ok").to_numpy()] = np.nan
    zt = truth.h_mm[~truth.is_duplicate]
    sdef = VideoSummaryDef(tuple(video_bins(zt, 6)))
    st = video_frame_summaries(zt, sdef).mean(axis=0)
    return {"seed": seed, "eps": eps, "complete_fraction": res.beads_detected_fraction,
            "imputed_fraction": res.imputed_fraction, "truth": st,
            "complete": video_frame_summaries(complete, sdef).mean(axis=0) - st,
            "filled": video_frame_summaries(res.filled_heights_mm, sdef).mean(axis=0) - st}


def run(args) -> int:
    from tqdm import tqdm
    t = time.perf_counter()
    rows = [one_video(s, args.fill_case) for s in tqdm(range(args.fill_videos), unit="video",
                                                        desc="fill-in check")]
    ok = [r for r in rows if "error" not in r]
    for r in rows:
        if "error" in r:
            print(f"[fill]  seed {r['seed']}: not read: {r['error']}")
            continue
        print(f"[fill]  seed {r['seed']}, eps {r['eps']:.3f}: all beads in "
              f"{100 * r['complete_fraction']:.0f} % of frames, {100 * r['imputed_fraction']:.1f} % "
              f"of positions filled; h - truth: complete frames {r['complete'][0]:+.3f} mm, "
              f"filled {r['filled'][0]:+.3f} mm; largest bin count - truth: complete "
              f"{np.max(np.abs(r['complete'][1:])):.3f}, filled {np.max(np.abs(r['filled'][1:])):.3f}")
    if ok:
        c = np.array([r["complete"] for r in ok])
        f = np.array([r["filled"] for r in ok])
        print(f"[fill]  {len(ok)} of {len(rows)} videos ({args.fill_case}): h - truth, complete "
              f"frames {c[:, 0].min():+.3f}..{c[:, 0].max():+.3f} mm, filled "
              f"{f[:, 0].min():+.3f}..{f[:, 0].max():+.3f} mm; largest |bin count - truth|: "
              f"complete {np.abs(c[:, 1:]).max():.3f}, filled {np.abs(f[:, 1:]).max():.3f} beads "
              f"({time.perf_counter() - t:.0f} s)")
    return 0 if len(ok) == len(rows) else 1
