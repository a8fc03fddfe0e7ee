"""The scale from gravity (free flight between frames) and its combination with the diameter's."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from beadcol.common.errors import InputError
from beadcol.common.runfolder import read_experiment, write_experiment
from beadcol.fitting.sim_vision import sim_trajectory
from tests.vision._helpers import D_MM, SMALL, make_run
from beadcol.vision import _kernels as K
from beadcol.vision import analyse_run
from beadcol.vision.calibrate import (GRAVITY_DEFAULT_REL_ERR, MIN_FREE_TRIPLES, _frame_groups,
                              gravity_from_heights)
from beadcol.vision.synthetic import render_run

FPS = 50.0


@pytest.mark.parametrize("engine", ["python", "numba"])
def test_peak_em_recovers_the_peak(rng, engine):
    """A peak over continua that start at it, more above than below (as kicks from below)."""
    x = np.concatenate([rng.normal(-26.0, 0.12, 300), -26.0 + rng.uniform(0, 1.5, 150),
                        -26.0 - rng.uniform(0, 1.5, 50)])
    x = x[np.abs(x + 26.0) <= 1.5]
    par = np.array([-25.9, 0.2, 0.5, 0.25])
    it = K.kernel("peak_em", engine)(x, -27.5, -24.5, par, 1e-9, 1000, np.empty(x.size))
    assert 0 < it < 1000
    assert par[0] == pytest.approx(-26.0, abs=4 * 0.12 / math.sqrt(300))
    assert par[1] == pytest.approx(0.12, rel=0.15)
    assert par[2] * x.size == pytest.approx(300, rel=0.1)
    assert par[3] * x.size == pytest.approx(150, rel=0.25)  # the continuum above


def test_peak_em_engines_agree(rng):
    x = np.concatenate([rng.normal(3.0, 0.2, 100), rng.uniform(1.0, 5.0, 80)])
    out = []
    for eng in ("python", "numba"):
        par = np.array([2.8, 0.3, 0.5, 0.25])
        r = np.empty(x.size)
        it = K.kernel("peak_em", eng)(x, 1.0, 5.0, par, 1e-10, 2000, r)
        out.append((it, par, r))
    assert out[0][0] == out[1][0]
    np.testing.assert_allclose(out[0][1], out[1][1], rtol=1e-12)
    np.testing.assert_allclose(out[0][2], out[1][2], rtol=1e-10, atol=1e-14)


def _kicked_flights(rng, frames=300, beads=6, g_px=49050.0, noise=0.05, kicks_per_frame=0.4):
    """Heights of beads falling freely under ``g_px`` (px/s^2) between velocity kicks at random
    times (collisions: either sign, a few px per frame, some tiny), sampled at the frame times
    with Gaussian localisation noise; 3 % of frames lost (a wrong dot count)."""
    t = np.arange(frames) / FPS
    z = np.empty((frames, beads))
    for b in range(beads):
        n = rng.poisson(kicks_per_frame * frames)
        tk = rng.uniform(0, t[-1], n)
        dv = rng.choice([-1, 1], n) * rng.exponential(150.0, n)  # px/s: ~3 px per frame
        z[:, b] = 200 * b + 40 * t - 0.5 * g_px * t * t + np.sum(
            dv[None, :] * np.maximum(t[:, None] - tk[None, :], 0.0), axis=1)
    z += rng.normal(0, noise, z.shape)
    z[rng.random(frames) < 0.03] = np.nan
    return z


def test_gravity_from_heights_recovers_g_and_its_error_covers(rng):
    """On kinematic flights with known g: the estimate is unbiased and its jackknife error
    covers the scatter over independent draws at about the nominal rate."""
    g_px = 49050.0
    pulls, rel = [], []
    for _ in range(40):
        z = _kicked_flights(rng, g_px=g_px)
        gf = gravity_from_heights(z, FPS, noise_px=0.05)
        assert gf.success, gf.message
        assert gf.jackknife_groups == 10 and gf.free_triples >= MIN_FREE_TRIPLES
        pulls.append((gf.g_px_s2 - g_px) / gf.g_px_s2_err)
        rel.append(gf.g_px_s2_err / g_px)
    a = np.abs(pulls)
    assert 0.55 <= np.mean(a < 1) <= 0.9 and np.mean(a < 2) >= 0.88, np.round(pulls, 2)
    assert abs(np.mean(pulls)) < 0.4, np.round(pulls, 2)
    assert np.median(rel) < 0.002  # 0.1 % of g from 300 frames of 6 beads


def test_no_free_flight_is_a_clear_failure(rng):
    """A column at rest (second differences 0), beads riding the plate (a sinusoid) and too few
    frames: no scale from gravity, and the message says why."""
    t = np.arange(300) / FPS
    rest = 100.0 + 15.0 * np.arange(4)[None, :] + rng.normal(0, 0.05, (300, 4))
    gf = gravity_from_heights(rest, FPS, noise_px=0.05)
    assert not gf.success and "falling" in gf.message and math.isnan(gf.g_px_s2)
    ride = rest + 5.0 * np.sin(2 * np.pi * 21.0 * t)[:, None]
    # touching beads share the plate's second difference (sampled at 21 Hz / 50 fps, it piles
    # up at the sinusoid's extremes): left out as moving together, and bead 1 with them (it
    # touches bead 2)
    assert gravity_from_heights(ride, FPS, noise_px=0.05).success  # the pile-up, when not told
    gf = gravity_from_heights(ride, FPS, noise_px=0.05, contact_px=15.0)
    assert not gf.success and "clear of contact" in gf.message, gf.message
    assert "fewer than 3" in gravity_from_heights(rest[:2], FPS).message


def test_beads_near_contact_are_left_out_of_the_free_flight_fit(rng):
    """Four beads in free flight, far apart, except that bead 2 flies half a pixel above
    contact with bead 1 in frames 100..199: with the contact distance known, every triple with
    a frame in that stretch is left out for both beads (a collision there would spoil the
    second difference by about the distance to contact), and none else; g within its error."""
    g_px, contact, noise, frames = 49050.0, 15.0, 0.05, 300
    t = np.arange(frames) / FPS
    flight = 30.0 * t - 0.5 * g_px * (t % 0.4) ** 2  # a bounce every 20 frames
    z = np.column_stack([flight + 1000.0 * b for b in range(4)])
    z[100:200, 1] = z[100:200, 0] + contact + 0.5
    z += rng.normal(0, noise, z.shape)
    free = gravity_from_heights(z, FPS, noise_px=noise)
    gf = gravity_from_heights(z, FPS, noise_px=noise, contact_px=contact)
    assert free.success and gf.success, (free.message, gf.message)
    # triples k (centre frame) with a frame in 100..199: k = 99..200, 102 a bead, 2 beads
    assert free.n_triples - gf.n_triples == 2 * 102
    assert abs(gf.g_px_s2 - g_px) < 3 * gf.g_px_s2_err


def test_peak_width_is_judged_against_the_measured_noise(rng):
    """Heights localised 3x worse than the nominal noise (streaks, defocus): the free-flight
    peak is 3x wider than the nominal noise allows, and accepted because the third
    differences of consecutive free triples measure that noise; g within its error."""
    g_px = 49050.0
    z = _kicked_flights(rng, g_px=g_px, noise=0.15, kicks_per_frame=0.2)
    gf = gravity_from_heights(z, FPS, noise_px=0.05)
    assert gf.success, gf.message
    assert gf.noise_px > 1.6 * math.sqrt(6) * 0.05
    assert abs(gf.g_px_s2 - g_px) < 3 * gf.g_px_s2_err


def _free_flying_run(folder, seed, n_frames=300, camera=SMALL, fps_toml=None, dropped=None):
    """A simulated 4-bead column that flies freely often enough (eps = 0.8, Gamma = 2.1), on
    the test camera, without mm_per_px; the lab's g (the simulation's) given."""
    tr, _, _ = sim_trajectory(n_frames, beads=4, eps=0.8, diameter_mm=D_MM, frequency_hz=21.0,
                              amplitude_mm=1.2, transient_periods=40, seed=seed)
    info = render_run(folder, tr, camera, bead_diameter_mm=D_MM, frequency_hz=21.0,
                      amplitude_mm=1.2, rng=np.random.default_rng(seed + 1), n_frames=n_frames,
                      write_mm_per_px=False, dropped_frames=dropped)
    if fps_toml is not None:
        cam = {"fps": fps_toml, "exposure_ms": camera.exposure_ms}
        if camera.fiducial_offset_mm is not None:
            cam["fiducial_offset_mm"] = camera.fiducial_offset_mm
        write_experiment(folder, beads=4, bead_diameter_mm=D_MM, frequency_hz=21.0,
                         amplitude_mm=1.2, camera=cam, site={"gravity_m_s2": 9.81})
        return info, read_experiment(folder)
    return info, replace(read_experiment(folder), gravity_m_s2=9.81)


@pytest.fixture(scope="module")
def free_runs(tmp_path_factory):
    """12 simulated runs of the free-flying column (300 frames), with a fiducial, analysed."""
    out = []
    for j in range(12):
        folder = tmp_path_factory.mktemp(f"free{j}")
        info, exp = _free_flying_run(folder, 700 + 2 * j)
        out.append((info, analyse_run(exp)))
    return out


def test_gravity_scale_alone_recovers_the_true_scale(free_runs):
    """The scale from gravity alone, on videos of simulated columns: within its error of the
    truth (coverage, the criteria of ``test_calibration_errors_cover_the_truth``), more precise
    than the diameter's, and not inflated out of use.  It reads a little high on this column
    (kicks from below spoil more triples than kicks from above): here a mean pull of +0.6 (5 of
    12 within 1 sigma, all within 2); over 40 videos of the same column +0.021 % +- 0.013 %
    against an RMS error of 0.082 %."""
    pulls, prec, prec_d = [], [], []
    for _, r in free_runs:
        c = r.calibration
        assert c.gravity_fit.success, c.gravity_fit.message
        assert c.gravity_m_s2 == 9.81 and "experiment.toml" in c.gravity_source
        pulls.append((c.mm_per_px_gravity - SMALL.mm_per_px) / c.mm_per_px_gravity_err)
        prec.append(c.mm_per_px_gravity_err / c.mm_per_px_gravity)
        prec_d.append(c.mm_per_px_diameter_err / c.mm_per_px_diameter)
    a = np.abs(pulls)
    assert np.sum(a < 2) >= 5 * a.size // 6 and np.sum(a < 1) >= 2 * a.size // 6, np.round(pulls, 2)
    assert a.max() < 3.5, np.round(pulls, 2)
    assert np.median(a) > 0.25, np.round(pulls, 2)
    assert np.median(prec) < 0.003 and np.median(prec) < 0.5 * np.median(prec_d)


def test_combined_scale_and_h_cm_errors_cover_the_truth(free_runs):
    """The combined scale (inverse-variance weighted) and h_cm's calibration error against the
    truth of the same exposures, over the same runs."""
    sp, hp = [], []
    for info, r in free_runs:
        c = r.calibration
        assert c.scale_source == "bead diameter + gravity", r.warnings
        wd, wg = c.mm_per_px_diameter_err ** -2, c.mm_per_px_gravity_err ** -2
        assert c.mm_per_px == pytest.approx((wd * c.mm_per_px_diameter + wg * c.mm_per_px_gravity)
                                            / (wd + wg))
        assert c.mm_per_px_err == pytest.approx((wd + wg) ** -0.5)
        sp.append((c.mm_per_px - SMALL.mm_per_px) / c.mm_per_px_err)
        hp.append((r.h_cm_mm - info["h_cm_mm"]) / r.h_cm_cal_err_mm)
    for p in (sp, hp):
        a = np.abs(p)
        assert np.sum(a < 2) >= 5 * a.size // 6 and np.sum(a < 1) >= 2 * a.size // 6, np.round(p, 2)
        assert np.median(a) > 0.25, np.round(p, 2)


def test_wrong_fps_warns_that_the_scales_disagree(tmp_path):
    """A frame rate 4 % off in experiment.toml puts the gravity scale 8 % off (it goes with
    fps^2): the two scales disagree, the warning says so and names camera.fps, and the more
    precise one is used."""
    info, exp = _free_flying_run(tmp_path, 800, fps_toml=48.0)
    assert exp.fps == 48.0 and exp.gravity_m_s2 == 9.81
    r = analyse_run(exp)
    c = r.calibration
    assert c.gravity_fit.success
    assert c.mm_per_px_gravity == pytest.approx(SMALL.mm_per_px * (50 / 48) ** 2, rel=0.01)
    msg = [w for w in r.warnings if "disagree" in w]
    assert len(msg) == 1 and "camera.fps" in msg[0] and "the more precise" in msg[0]
    if c.mm_per_px_gravity_err < c.mm_per_px_diameter_err:
        assert c.scale_source == "gravity" and r.mm_per_px == c.mm_per_px_gravity
    else:
        assert c.scale_source == "bead diameter" and r.mm_per_px == c.mm_per_px_diameter
        assert r.mm_per_px == pytest.approx(SMALL.mm_per_px, rel=0.01)


def test_dropped_frames_spoil_only_their_triples(tmp_path):
    """A dropped frame puts the frames after it early, which spoils the fiducial's sinusoid
    (a warning) but only the triples that span the drop: the gravity scale still holds."""
    info, exp = _free_flying_run(tmp_path, 806, dropped=[60, 61, 150, 151, 152, 240])
    r = analyse_run(exp)
    c = r.calibration
    assert r.frames == 294 and any("dropped frames" in w for w in r.warnings)
    assert c.gravity_fit.success, c.gravity_fit.message
    assert abs(c.mm_per_px_gravity - SMALL.mm_per_px) < 3 * c.mm_per_px_gravity_err
    assert c.mm_per_px_gravity_err / c.mm_per_px_gravity < 0.003


def test_given_scale_is_checked_against_gravity(tmp_path):
    """With camera.mm_per_px the scale from gravity is a check only: a wrong given scale warns."""
    info, exp = _free_flying_run(tmp_path, 802)
    r = analyse_run(replace(exp, mm_per_px=0.21))
    assert r.mm_per_px == 0.21 and r.calibration.scale_source == "experiment.toml"
    assert r.calibration.mm_per_px_gravity == pytest.approx(0.2, rel=0.005)
    assert any("disagrees with camera.mm_per_px" in w for w in r.warnings)
    r = analyse_run(replace(exp, mm_per_px=0.2))
    assert not any("gravity" in w for w in r.warnings)


def test_no_free_flight_falls_back_to_the_diameter(tmp_path, rng):
    """The kinematic test column rides the moving plate and never falls freely: the scale is
    the diameter's alone, and a warning says why."""
    make_run(tmp_path, rng, n_frames=60, write_mm_per_px=False)
    r = analyse_run(tmp_path, setup_frames=30)
    c = r.calibration
    assert c.scale_source == "bead diameter" and not c.gravity_fit.success
    assert c.mm_per_px_gravity is None and c.mm_per_px == c.mm_per_px_diameter
    msg = [w for w in r.warnings if "no scale from gravity" in w]
    assert len(msg) == 1 and c.gravity_fit.message in msg[0]
    d = r.to_dict()
    for key in ("mm_per_px_diameter", "mm_per_px_diameter_err", "mm_per_px_gravity",
                "mm_per_px_gravity_err", "gravity_m_s2"):
        assert key in d
    assert d["mm_per_px_gravity"] is None


def test_default_gravity_carries_its_error(tmp_path):
    """Without [site] gravity_m_s2 the default 9.81 is used, and its spread as the lab's g is in
    the gravity scale's error; a given g sets the scale in proportion and drops that term."""
    info, exp = _free_flying_run(tmp_path, 804)
    r_given = analyse_run(exp)
    r_def = analyse_run(replace(exp, gravity_m_s2=None))
    r_980 = analyse_run(replace(exp, gravity_m_s2=9.80))
    cg, cd, c9 = r_given.calibration, r_def.calibration, r_980.calibration
    assert cd.gravity_m_s2 == 9.81 and "default" in cd.gravity_source
    assert cd.mm_per_px_gravity == cg.mm_per_px_gravity
    rel_g = cg.mm_per_px_gravity_err / cg.mm_per_px_gravity
    assert cd.mm_per_px_gravity_err / cd.mm_per_px_gravity == pytest.approx(
        math.hypot(rel_g, GRAVITY_DEFAULT_REL_ERR))
    assert c9.mm_per_px_gravity == pytest.approx(cg.mm_per_px_gravity * 9.80 / 9.81, rel=1e-12)


@pytest.mark.parametrize("value, match", [("-9.8", "'site.gravity_m_s2' must be > 0"),
                                          ('"9.8"', "'site.gravity_m_s2' must be a number")])
def test_site_gravity_is_validated(tmp_path, value, match):
    write_experiment(tmp_path, beads=4, bead_diameter_mm=3.0, frequency_hz=21.0,
                     amplitude_mm=1.0, site={"gravity_m_s2": 9.80665})
    assert read_experiment(tmp_path).gravity_m_s2 == 9.80665
    text = (tmp_path / "experiment.toml").read_text()
    (tmp_path / "experiment.toml").write_text(text.replace("9.80665", value))
    with pytest.raises(InputError, match=match):
        read_experiment(tmp_path)
    (tmp_path / "experiment.toml").write_text(text.replace("gravity_m_s2", "g"))
    with pytest.raises(InputError, match="unknown key 'site.g'"):
        read_experiment(tmp_path)


def test_frame_groups_of_triples_match_the_diameters():
    """The gravity jackknife groups triples by their centre frame into the diameter's blocks."""
    g = _frame_groups(np.arange(300))
    assert g.min() == 0 and g.max() == 9 and np.all(np.diff(g) >= 0)


@pytest.mark.parametrize("field, value", [("bead_diameter_mm", D_MM / 10), ("mm_per_px", 2.0)])
def test_impossible_scale_is_an_error_naming_the_field(tmp_path, capsys, field, value):
    """A bead diameter ten times too small (no mm_per_px), or a given scale ten times too
    large, puts the scale it gives a factor 10 from the scale of free fall, hundreds of their
    errors apart: no result, an error naming the field (exit code 1 from the command line),
    and nothing written."""
    from beadcol.fitting.cli import main
    info, exp = _free_flying_run(tmp_path / "run", 808)
    bad = replace(exp, **{field: value})
    with pytest.raises(InputError) as e:
        analyse_run(bad)
    assert field in str(e.value) and "impossible" in str(e.value)
    write_experiment(tmp_path / "run", beads=4, bead_diameter_mm=bad.bead_diameter_mm,
                     frequency_hz=21.0, amplitude_mm=1.2,
                     camera={"fps": 50.0, "exposure_ms": SMALL.exposure_ms,
                             "fiducial_offset_mm": SMALL.fiducial_offset_mm,
                             **({"mm_per_px": bad.mm_per_px} if bad.mm_per_px else {})},
                     site={"gravity_m_s2": 9.81})
    rc = main(["video", str(tmp_path / "run"), "--out", str(tmp_path / "out"), "-q"])
    err = capsys.readouterr().err
    assert rc != 0 and field in err, err
    assert not (tmp_path / "out").exists()
