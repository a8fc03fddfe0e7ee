"""Forward model: render a CCD video of the light dots from bead trajectories.

The trajectories come in as plain arrays (no dependency on :mod:`sim`):

* ``t_s`` (M,) -- sample times (s), increasing, dense enough to resolve the
  motion within one exposure (several samples per exposure);
* ``z_m`` (M, N) -- bead-centre heights (m) above the plate's *mean* surface,
  diameter-dependent coordinates (bead 1 lowest; touching beads at rest on a
  plate at its mean position have ``z_i = (i - 1/2) d``);
* ``plate_z_m`` (M,) -- the plate surface's position (m), ``A sin(omega t)``.

:func:`render_run` writes a complete run folder (``experiment.toml``, the video,
``truth.parquet`` and ``truth.json`` with the ground truth).  The camera is a
:class:`Camera`: a pixel-integrated Gaussian PSF for each dot, the dot's motion
integrated over the exposure, Poisson shot noise plus Gaussian read noise,
8-bit quantisation, a background with the brass block, the window's edges and a
glare spot, vignetting, a small tilt of the column, hot pixels, an optional
fiducial on the vibrating cell, optional lossy compression and dropped frames.

:func:`bouncing_column` and :func:`resting_column` make kinematic test
trajectories (ordered, never overlapping, touching often) for small unit tests;
the demo and the benchmark render the event-driven simulation's trajectories
(coupled outside this package, in ``data/demo/make_vision_demo.py`` and
:mod:`beadcol.fitting.sim_vision`).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from beadcol.common.errors import ParameterError, check_finite
from beadcol.common.constants import G_M_S2
from beadcol.common.runfolder import write_experiment
from beadcol.common.tables import write_json, write_table
from beadcol.vision._kernels import check_engine, kernel

FORMATS = ("png", "ffv1", "mjpg", "mp4v")


@dataclass(frozen=True)
class Trajectory:
    """Bead and plate positions sampled densely in time (SI units)."""

    t_s: np.ndarray
    z_m: np.ndarray
    plate_z_m: np.ndarray

    def __post_init__(self):
        t = np.asarray(self.t_s, float)
        z = np.asarray(self.z_m, float)
        p = np.asarray(self.plate_z_m, float)
        if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0):
            raise ParameterError(f"t_s: expected an increasing 1-D array of >= 2 times, got shape "
                                 f"{t.shape}")
        if z.ndim != 2 or z.shape[0] != t.size:
            raise ParameterError(f"z_m: expected shape ({t.size}, N), got {z.shape}")
        if p.shape != t.shape:
            raise ParameterError(f"plate_z_m: expected shape {t.shape}, got {p.shape}")
        if not (np.all(np.isfinite(z)) and np.all(np.isfinite(p))):
            raise ParameterError("z_m, plate_z_m: expected finite values")
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "z_m", z)
        object.__setattr__(self, "plate_z_m", p)


@dataclass(frozen=True)
class Camera:
    """The camera and the scene of the forward model (units in the names).

    The column's axis passes through (``axis_x_px``, ``plate_y_px``), the image
    point of the plate's mean surface, and is tilted by ``tilt_deg`` from the
    image's vertical (positive: leaning right going up).  Electrons are
    photo-electrons per exposure; ``dot_electrons`` is the whole dot.
    """

    width_px: int = 96
    height_px: int = 480
    mm_per_px: float = 0.15
    tilt_deg: float = 2.0
    axis_x_px: float = 47.3
    plate_y_px: float = 420.4
    fps: float = 50.0
    exposure_ms: float = 1.0
    psf_sigma_px: float = 1.4
    dot_electrons: float = 3000.0
    background_electrons: float = 30.0
    read_noise_electrons: float = 6.0
    electrons_per_adu: float = 2.0
    offset_adu: float = 6.0
    vignetting: float = 0.3
    brass_electrons: float = 120.0
    window_electrons: float = 200.0
    window_half_width_px: float = 38.0
    groove_half_width_mm: float = 1.5
    glare_electrons: float = 1500.0
    glare_xy_px: tuple = (20.0, 150.0)
    glare_sigma_px: float = 9.0
    hot_pixels: int = 6
    hot_pixel_electrons: float = 500.0
    fiducial_offset_mm: float | None = 5.0
    fiducial_electrons: float = 3000.0
    format: str = "mjpg"
    quality: int = 92
    pattern_seed: int = 7

    def validate(self) -> "Camera":
        """Check every field; raises :class:`ParameterError` naming the first bad one."""
        for name in ("width_px", "height_px"):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and 16 <= v <= 8192):
                raise ParameterError(f"camera.{name}: expected an integer in [16, 8192], got {v!r}")
        pos = ("mm_per_px", "fps", "psf_sigma_px", "electrons_per_adu")
        for name in pos:
            check_finite(f"camera.{name}", getattr(self, name), lo=0, lo_open=True)
        nonneg = ("exposure_ms", "dot_electrons", "background_electrons", "read_noise_electrons",
                  "offset_adu", "brass_electrons", "window_electrons", "glare_electrons",
                  "hot_pixel_electrons", "fiducial_electrons", "groove_half_width_mm",
                  "window_half_width_px", "glare_sigma_px")
        for name in nonneg:
            check_finite(f"camera.{name}", getattr(self, name), lo=0)
        check_finite("camera.tilt_deg", self.tilt_deg, lo=-20, hi=20)
        check_finite("camera.vignetting", self.vignetting, lo=0, hi=0.9)
        if self.exposure_ms * 1e-3 * self.fps > 1.0:
            raise ParameterError(f"camera.exposure_ms: {self.exposure_ms} ms is longer than one "
                                 f"frame at {self.fps} fps")
        if self.format not in FORMATS:
            raise ParameterError(f"camera.format: expected one of {', '.join(FORMATS)}, got "
                                 f"{self.format!r}")
        if self.fiducial_offset_mm is not None:
            check_finite("camera.fiducial_offset_mm", self.fiducial_offset_mm, lo=0, lo_open=True)
        return self

    # -- geometry ---------------------------------------------------------
    def project(self, z_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Image (x, y) in px of points on the axis at heights ``z_mm`` (mm)."""
        u = np.asarray(z_mm, float) / self.mm_per_px
        th = math.radians(self.tilt_deg)
        return self.axis_x_px + u * math.sin(th), self.plate_y_px - u * math.cos(th)

    def background_electrons_map(self) -> np.ndarray:
        """The static scene (electrons per pixel per exposure), before vignetting."""
        h, w = self.height_px, self.width_px
        yy, xx = np.mgrid[0:h, 0:w].astype(float)
        th = math.radians(self.tilt_deg)
        xa = self.axis_x_px + (self.plate_y_px - yy) * math.tan(th)
        perp = (xx - xa) * math.cos(th)
        rng = np.random.default_rng(self.pattern_seed)
        import cv2
        tex = cv2.GaussianBlur(rng.normal(size=(h, w)), (0, 0), 5.0)
        tex /= max(tex.std(), 1e-12)
        groove = self.groove_half_width_mm / self.mm_per_px

        def step(x):  # a step blurred over ~1 px
            return 0.5 * (1.0 + np.tanh(x / 0.7))

        bg = np.full((h, w), self.background_electrons)
        inside_window = step(self.window_half_width_px - np.abs(perp))
        brass = step(np.abs(perp) - groove) * self.brass_electrons * np.clip(1 + 0.3 * tex, 0, None)
        bg += inside_window * brass + (1 - inside_window) * self.window_electrons
        gx, gy = self.glare_xy_px
        bg += self.glare_electrons * np.exp(-((xx - gx) ** 2 + (yy - gy) ** 2)
                                            / (2 * self.glare_sigma_px ** 2))
        return bg

    def vignetting_map(self) -> np.ndarray:
        """Relative illumination, 1 at the image centre, ``1 - vignetting`` at the corners."""
        h, w = self.height_px, self.width_px
        yy, xx = np.mgrid[0:h, 0:w].astype(float)
        r2 = ((xx - (w - 1) / 2) ** 2 + (yy - (h - 1) / 2) ** 2) / (((w - 1) / 2) ** 2 + ((h - 1) / 2) ** 2)
        return 1.0 - self.vignetting * r2

    def hot_pixel_map(self) -> np.ndarray:
        """Indices (row, col) of the hot pixels, half of them inside the column's band."""
        rng = np.random.default_rng(self.pattern_seed + 1)
        n = self.hot_pixels
        rows = rng.integers(2, self.height_px - 2, size=n)
        cols = rng.integers(2, self.width_px - 2, size=n)
        th = math.radians(self.tilt_deg)
        for k in range(n // 2):  # on the axis, where the dots are looked for
            xa = self.axis_x_px + (self.plate_y_px - rows[k]) * math.tan(th)
            cols[k] = int(round(xa + rng.integers(-2, 3)))
        return np.stack([rows, np.clip(cols, 0, self.width_px - 1)], axis=1)


def render_frame(z_mm: np.ndarray, fiducial_mm: np.ndarray | None, camera: Camera,
                 rng: np.random.Generator | None, *, static: tuple | None = None,
                 engine: str = "auto") -> tuple[np.ndarray, np.ndarray]:
    """Render one exposure.

    Parameters
    ----------
    z_mm : ndarray, shape (S, N)
        Bead heights (mm, from the plate's mean surface) at S instants spread
        evenly over the exposure; each instant carries ``1/S`` of the light.
    fiducial_mm : ndarray, shape (S,) or None
        Height of the fiducial at the same instants (mm), or None for none.
    camera : Camera
    rng : numpy.random.Generator or None
        Source of the shot and read noise; None returns the noise-free image.
    static : tuple, optional
        ``(background_electrons_map, vignetting_map, hot_pixel_map)`` precomputed
        for speed (see :meth:`Camera.background_electrons_map` etc.).
    engine : {'auto', 'python', 'numba'}

    Returns
    -------
    frame : ndarray of uint8, shape (height_px, width_px)
        The 8-bit image (ADU), or a float image of expected ADU if ``rng`` is None.
    mean_electrons : ndarray of float, shape (height_px, width_px)
        Expected electrons per pixel (the input of the Cramer--Rao bound).
    """
    eng = check_engine(engine)
    z = np.atleast_2d(np.asarray(z_mm, float))
    if static is None:
        static = (camera.background_electrons_map(), camera.vignetting_map(), camera.hot_pixel_map())
    bg, vig, hot = static
    s = z.shape[0]
    xs, ys = camera.project(z.ravel())
    ws = np.full(xs.size, camera.dot_electrons / s)
    if fiducial_mm is not None:
        fx, fy = camera.project(np.asarray(fiducial_mm, float).ravel())
        xs, ys = np.concatenate([xs, fx]), np.concatenate([ys, fy])
        ws = np.concatenate([ws, np.full(fx.size, camera.fiducial_electrons / fx.size)])
    dots = np.zeros((camera.height_px, camera.width_px))
    kernel("render_points", eng)(dots, xs, ys, ws, float(camera.psf_sigma_px))
    mu = (bg + dots) * vig
    if hot.size:
        mu[hot[:, 0], hot[:, 1]] += camera.hot_pixel_electrons
    if rng is None:
        return camera.offset_adu + mu / camera.electrons_per_adu, mu
    e = rng.poisson(mu) + rng.normal(0.0, camera.read_noise_electrons, size=mu.shape)
    adu = np.clip(np.rint(camera.offset_adu + e / camera.electrons_per_adu), 0, 255)
    return adu.astype(np.uint8), mu


def render_run(folder: str | Path, trajectory: Trajectory, camera: Camera, *,
               bead_diameter_mm: float, frequency_hz: float, amplitude_mm: float,
               rng: np.random.Generator, n_frames: int | None = None, t0_s: float | None = None,
               dropped_frames=None, write_mm_per_px: bool = True, write_fps: bool = True,
               write_exposure: bool = True, material: str = "steel (synthetic)",
               engine: str = "auto") -> dict:
    """Render a run folder from a trajectory; the ground truth is written beside the video.

    Parameters
    ----------
    folder : path
        Created if missing.  Receives ``experiment.toml``, the video
        (``frames/*.png``, ``video.avi`` for ffv1/mjpg, ``video.mp4`` for mp4v),
        ``truth.parquet`` (one row per *written* frame: ``frame``,
        ``source_frame``, ``t_s``, ``plate_mm``, ``fiducial_mm``, ``z{i}_mm``,
        ``x{i}_px``, ``y{i}_px``: exposure averages) and ``truth.json`` (the
        camera, the true calibration and h_cm).
    trajectory : Trajectory
    camera : Camera
    bead_diameter_mm, frequency_hz, amplitude_mm : float
        Written into ``experiment.toml``.
    rng : numpy.random.Generator
        Noise source (the fixed pattern -- texture, hot pixels -- comes from
        ``camera.pattern_seed``).
    n_frames : int, optional
        Frames to render; default as many as the trajectory covers.
    t0_s : float, optional
        Centre time of the first exposure (s); default the earliest possible.
    dropped_frames : array of int, optional
        Indices of frames the camera drops (not written; the file's frame rate
        is unchanged, so the frames after a drop come early).
    write_mm_per_px, write_fps, write_exposure : bool
        Whether ``experiment.toml`` states the scale, rate and exposure
        (without ``mm_per_px`` the pipeline must calibrate from the diameter).

    Returns
    -------
    dict
        The contents of ``truth.json``.
    """
    eng = check_engine(engine)
    camera.validate()
    if not isinstance(trajectory, Trajectory):
        raise ParameterError(f"trajectory: expected a Trajectory, got {type(trajectory).__name__}")
    d = check_finite("bead_diameter_mm", bead_diameter_mm, lo=0, lo_open=True)
    check_finite("frequency_hz", frequency_hz, lo=0, lo_open=True)
    check_finite("amplitude_mm", amplitude_mm, lo=0)
    t, zt, pt = trajectory.t_s, trajectory.z_m * 1e3, trajectory.plate_z_m * 1e3
    n_beads = zt.shape[1]
    exp_s = camera.exposure_ms * 1e-3
    if t0_s is None:
        t0_s = t[0] + exp_s / 2
    last = int(math.floor((t[-1] - exp_s / 2 - t0_s) * camera.fps + 1e-9)) + 1
    if t0_s - exp_s / 2 < t[0] or last < 1:
        raise ParameterError(f"t0_s: the first exposure [{t0_s - exp_s / 2:.4g}, "
                             f"{t0_s + exp_s / 2:.4g}] s is outside the trajectory "
                             f"[{t[0]:.4g}, {t[-1]:.4g}] s")
    n_frames = last if n_frames is None else int(n_frames)
    if not 1 <= n_frames <= last:
        raise ParameterError(f"n_frames: expected 1..{last} (the trajectory's length), got {n_frames}")
    drop = set(int(i) for i in (dropped_frames if dropped_frames is not None else ()))
    dt = np.median(np.diff(t))
    speed = np.max(np.abs(np.diff(zt, axis=0))) / dt / camera.mm_per_px  # px/s
    n_sub = 1 if exp_s == 0 else int(min(256, max(3, math.ceil(speed * exp_s / 0.2))))
    if exp_s > 0 and exp_s / dt < 2 and n_sub > 3:
        import warnings
        warnings.warn(f"trajectory sampled every {dt * 1e3:.3g} ms, coarser than half the "
                      f"{camera.exposure_ms} ms exposure: the blur is interpolated linearly",
                      stacklevel=2)
    frac = (np.arange(n_sub) + 0.5) / n_sub - 0.5 if n_sub > 1 else np.zeros(1)
    static = (camera.background_electrons_map(), camera.vignetting_map(), camera.hot_pixel_map())
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    has_fid = camera.fiducial_offset_mm is not None

    rows = []
    writer = None
    tmp_video = None
    if camera.format == "png":
        frames_dir = folder / "frames"
        frames_dir.mkdir(exist_ok=True)
        for old in frames_dir.glob("*.png"):
            old.unlink()
    else:
        import cv2
        name = "video.mp4" if camera.format == "mp4v" else "video.avi"
        fourcc = {"ffv1": "FFV1", "mjpg": "MJPG", "mp4v": "mp4v"}[camera.format]
        target = folder / name
        tmp_video = folder / f".{name}.partial{target.suffix}"  # renamed when complete
        writer = cv2.VideoWriter(str(tmp_video), cv2.VideoWriter_fourcc(*fourcc), camera.fps,
                                 (camera.width_px, camera.height_px), False)
        if camera.format == "mjpg":
            writer.set(cv2.VIDEOWRITER_PROP_QUALITY, int(camera.quality))
        if not writer.isOpened():
            raise ParameterError(f"camera.format: OpenCV cannot write {camera.format!r} here")
    done = False
    try:
        out_k = 0
        for k in range(n_frames):
            if k in drop:
                continue
            tc = t0_s + k / camera.fps
            ts = tc + frac * exp_s
            zs = np.stack([np.interp(ts, t, zt[:, i]) for i in range(n_beads)], axis=1)
            ps = np.interp(ts, t, pt)
            fs = ps - camera.fiducial_offset_mm if has_fid else None
            img, _ = render_frame(zs, fs, camera, rng, static=static, engine=eng)
            if writer is None:
                import cv2
                if not cv2.imwrite(str(folder / "frames" / f"{out_k:06d}.png"), img):
                    raise ParameterError(f"{folder / 'frames'}: cannot write PNG frames")
            else:
                writer.write(img)
            zm = zs.mean(axis=0)
            xs, ys = camera.project(zs)
            row = {"frame": out_k, "source_frame": k, "t_s": tc, "plate_mm": ps.mean(),
                   "fiducial_mm": fs.mean() if has_fid else np.nan}
            for i in range(n_beads):
                row[f"z{i + 1}_mm"] = zm[i]
                row[f"x{i + 1}_px"] = xs[:, i].mean()
                row[f"y{i + 1}_px"] = ys[:, i].mean()
            rows.append(row)
            out_k += 1
        done = True
    finally:
        if writer is not None:
            writer.release()
            if done:
                import os
                os.replace(tmp_video, target)
            elif tmp_video.exists():
                tmp_video.unlink()

    truth = pd.DataFrame(rows)
    zcols = [f"z{i + 1}_mm" for i in range(n_beads)]
    h_frames = truth[zcols].to_numpy().mean(axis=1)
    cam = asdict(camera)
    cam["glare_xy_px"] = list(camera.glare_xy_px)
    info = {
        "beads": n_beads, "bead_diameter_mm": d, "frequency_hz": float(frequency_hz),
        "amplitude_mm": float(amplitude_mm), "frames_written": int(len(truth)),
        "frames_rendered": n_frames, "dropped_frames": sorted(drop), "camera": cam,
        "mm_per_px": camera.mm_per_px, "tilt_deg": camera.tilt_deg,
        "h_cm_mm": float(h_frames.mean()),
        "dilatation_mm": float((truth[zcols[-1]] - truth[zcols[0]]).mean() - (n_beads - 1) * d),
        "exposure_samples": n_sub,
        "plate_mean_mm": float(np.mean(pt)),
    }
    camera_toml = {}
    if write_fps:
        camera_toml["fps"] = float(camera.fps)
    if write_mm_per_px:
        camera_toml["mm_per_px"] = float(camera.mm_per_px)
    if write_exposure and camera.exposure_ms > 0:
        camera_toml["exposure_ms"] = float(camera.exposure_ms)
    if has_fid:
        camera_toml["fiducial_offset_mm"] = float(camera.fiducial_offset_mm)
    write_table(truth, folder / "truth.parquet", metadata={"units": "mm, px, s"})
    write_json(info, folder / "truth.json", digits=None)
    write_experiment(folder, beads=n_beads, bead_diameter_mm=d, frequency_hz=frequency_hz,
                     amplitude_mm=amplitude_mm, material=material, camera=camera_toml or None)
    return info


# -- kinematic test trajectories ------------------------------------------------------
def _plate(t, frequency_hz, amplitude_mm):
    return amplitude_mm * 1e-3 * np.sin(2 * np.pi * frequency_hz * t)


def resting_column(n_beads: int, bead_diameter_mm: float, *, duration_s: float,
                   sample_rate_hz: float, frequency_hz: float = 0.0, amplitude_mm: float = 0.0
                   ) -> Trajectory:
    """Touching beads riding on the plate: ``z_i = plate + (i - 1/2) d``.

    With ``amplitude_mm = 0`` the column is at rest and ``z_i = (i - 1/2) d``
    exactly (the analytic case).
    """
    n = _check_count("n_beads", n_beads)
    d = check_finite("bead_diameter_mm", bead_diameter_mm, lo=0, lo_open=True) * 1e-3
    t = np.arange(0.0, duration_s, 1.0 / sample_rate_hz)
    p = _plate(t, frequency_hz, amplitude_mm)
    z = p[:, None] + (np.arange(n) + 0.5)[None, :] * d
    return Trajectory(t, z, p)


def bouncing_column(n_beads: int, bead_diameter_mm: float, *, duration_s: float,
                    sample_rate_hz: float, frequency_hz: float, amplitude_mm: float,
                    rng: np.random.Generator, mean_hop_mm: float = 1.5,
                    mean_rest_s: float = 0.03, rest_fraction: float = 0.35) -> Trajectory:
    """A kinematic stand-in for a fluidised column: gaps that hop ballistically.

    The gap below each bead (to the plate for bead 1, to the bead below for the
    others) alternates between contact (gap 0, for an exponentially distributed
    time of mean ``mean_rest_s``, with probability ``rest_fraction``) and
    ballistic hops ``g(tau) = v tau - g tau^2 / 2`` of exponentially distributed
    apex height (mean ``mean_hop_mm``).  Heights are the plate plus the sums of
    the gaps and diameters, so beads stay ordered, never overlap and touch
    often.  Not dynamics: a test input with a known answer.
    """
    n = _check_count("n_beads", n_beads)
    d = check_finite("bead_diameter_mm", bead_diameter_mm, lo=0, lo_open=True) * 1e-3
    check_finite("duration_s", duration_s, lo=0, lo_open=True)
    check_finite("sample_rate_hz", sample_rate_hz, lo=0, lo_open=True)
    t = np.arange(0.0, duration_s, 1.0 / sample_rate_hz)
    gaps = np.zeros((t.size, n))
    for i in range(n):
        tau = 0.0
        g = gaps[:, i]
        while tau < duration_s:
            if rng.random() < rest_fraction:
                dur = rng.exponential(mean_rest_s)
                tau += dur
                continue
            h = rng.exponential(mean_hop_mm * 1e-3)
            v = math.sqrt(2 * G_M_S2 * h)
            dur = 2 * v / G_M_S2
            sel = (t >= tau) & (t < tau + dur)
            dt = t[sel] - tau
            g[sel] = np.maximum(v * dt - 0.5 * G_M_S2 * dt ** 2, 0.0)
            tau += dur
    p = _plate(t, frequency_hz, amplitude_mm)
    z = p[:, None] + d * (np.arange(n) + 0.5)[None, :] + np.cumsum(gaps, axis=1)
    return Trajectory(t, z, p)


def _check_count(name, v):
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
        raise ParameterError(f"{name}: expected a positive integer, got {v!r}")
    return int(v)


DEMO_SEED = 20261214

#: The demo's camera: the default one, taller (the sim's top bead reaches ~61 mm).
DEMO_CAMERA = Camera(height_px=512, plate_y_px=452.4)


def make_demo(folder: str | Path, trajectory: Trajectory, *, seed: int = DEMO_SEED,
              n_frames: int = 300, camera: Camera = DEMO_CAMERA) -> dict:
    """Render the shipped demo run folder deterministically from ``trajectory``.

    Ten steel beads, d = 2.99 mm, f = 21 Hz, A = 1.97 mm (the parameters of
    the paper's Fig. 10), filmed at 50 fps with 1 ms exposures, a 2 degree tilt,
    glare, hot pixels, a fiducial 5 mm below the plate and MJPG compression.
    ``experiment.toml`` leaves ``mm_per_px`` out, so the pipeline calibrates the
    scale from the bead diameter.  The trajectory comes from the caller (the demo
    script couples it to the event-driven simulation; :mod:`vision` never imports
    :mod:`sim`); the first exposure starts at its first sample.
    """
    rng = np.random.default_rng(seed)
    return render_run(folder, trajectory, camera, bead_diameter_mm=2.99, frequency_hz=21.0,
                      amplitude_mm=1.97, rng=rng, n_frames=n_frames, write_mm_per_px=False)


def crb_px(camera: Camera, z_mm: float, *, engine: str = "auto") -> float:
    """Cramer--Rao bound on the along-axis position of one static dot (px).

    The dot at height ``z_mm`` on the axis, no fiducial, no motion blur.  The
    noise model is the forward model's: Poisson shot noise of the expected
    electrons ``mu``, Gaussian read noise and 8-bit quantisation (variance
    ``mu + read_noise^2 + electrons_per_adu^2 / 12`` electrons^2 per pixel; the
    Poisson--Gaussian sum is treated as Gaussian).  Nuisance parameters -- the
    position across the axis, the dot's brightness and the local background
    level -- are estimated jointly (full Fisher matrix, inverted).  Saturation
    and compression are ignored (the bound holds for unsaturated, lossless
    frames).

    Returns
    -------
    float
        Standard deviation bound of the along-axis position (px).
    """
    camera.validate()
    from dataclasses import replace as _replace
    cam = _replace(camera, fiducial_offset_mm=None)
    static = (cam.background_electrons_map(), cam.vignetting_map(), np.zeros((0, 2), np.int64))
    hmm = 1e-3 * cam.mm_per_px  # 1e-3 px
    z = np.array([[z_mm]])
    _, mu = render_frame(z, None, cam, None, static=static, engine=engine)
    derivs = []
    for dz in (hmm, -hmm):
        derivs.append(render_frame(z + dz, None, cam, None, static=static, engine=engine)[1])
    d_s = (derivs[0] - derivs[1]) / 2e-3  # per px along the axis
    cx = _replace(cam, axis_x_px=cam.axis_x_px + 1e-3)
    cx2 = _replace(cam, axis_x_px=cam.axis_x_px - 1e-3)
    d_x = (render_frame(z, None, cx, None, static=static, engine=engine)[1]
           - render_frame(z, None, cx2, None, static=static, engine=engine)[1]) / 2e-3
    ca = _replace(cam, dot_electrons=cam.dot_electrons * 1.001)
    d_a = (render_frame(z, None, ca, None, static=static, engine=engine)[1] - mu) / 1e-3
    d_b = static[1]  # one more electron of background everywhere (vignetted)
    var = mu + cam.read_noise_electrons ** 2 + cam.electrons_per_adu ** 2 / 12.0
    x, y = cam.project(np.array([z_mm]))
    r = int(math.ceil(6 * cam.psf_sigma_px))
    iy, ix = int(round(y[0])), int(round(x[0]))
    sl = (slice(max(iy - r, 0), iy + r + 1), slice(max(ix - r, 0), ix + r + 1))
    J = np.stack([d[sl].ravel() for d in (d_s, d_x, d_a, d_b)], axis=1)
    w = 1.0 / var[sl].ravel()
    fisher = J.T @ (J * w[:, None])
    return float(math.sqrt(np.linalg.inv(fisher)[0, 0]))
