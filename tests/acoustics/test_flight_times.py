"""beadcol.acoustics.flight_times: impacts, classification, phases, T_fl, branches vs ground truth."""
from __future__ import annotations

import numpy as np
import pytest

from beadcol.acoustics import analyse_run, bifurcation_diagram, fit_inelastic_phase, open_trace
from beadcol.acoustics.flight_times import analyse_trace
from beadcol.acoustics.synthetic import inelastic_block_landings
from beadcol.common.errors import InputError, ParameterError
from beadcol.common.impacts import find_branches

from .conftest import A_MM, F_HZ, GAMMA, match


@pytest.fixture(scope="module")
def run_dir(period2_trace, tmp_path_factory):
    return period2_trace.write_run(tmp_path_factory.mktemp("run"))


@pytest.fixture(scope="module")
def result(run_dir):
    return analyse_run(run_dir)


def test_impacts_at_20db(result, period2_trace):
    err, missed, false = match(result.impacts["t_s"], period2_trace.impact_onsets_s)
    assert missed == 0 and false == 0
    # impact-to-impact timing (what T_fl sees): jitter about the common offset
    assert np.std(err) < 10e-6
    # the impact time is the collision instant: the strike-time model compensates the
    # contact's rise and the microphone's group delay (~11 us), leaving no common offset
    assert abs(np.median(err)) < 5e-6
    assert np.sqrt(np.mean(err ** 2)) < 10e-6


def test_flight_times_and_branches(result, period2_trace):
    true = period2_trace.flight_times_s
    assert result.flight_times_s.size == true.size
    assert np.sqrt(np.mean((result.flight_times_s - true) ** 2)) < 10e-6
    assert result.period == 2
    np.testing.assert_allclose(result.branches_s, find_branches(true, result.branch_tol_s),
                               atol=5e-6)


def test_in_flight_bead_clicks_are_not_impacts(tmp_path):
    """At 50 dB and 16 bits the weak mid-flight bead-bead clicks are detected -- and must
    not count as impacts.  (On an 8-bit scope they sit at 1-2 LSB and are lost.)"""
    from beadcol.acoustics.synthetic import block_collisions, synthesize_trace
    rng = np.random.default_rng(12)
    log = block_collisions(F_HZ, A_MM, 1.5, inflight_clicks=2.0, rng=rng)
    loud = synthesize_trace(log.t_s, log.pair, log.v_rel_m_s, frequency_hz=F_HZ,
                            amplitude_mm=A_MM, snr_db=50.0, bits=16, rng=rng)
    r = analyse_run(loud.write_run(tmp_path, bits=16))
    imp = loud.impact_onsets_s
    far = np.array([abs(imp - t).min() > 4e-3 for t in r.clicks["t_s"]])
    kinds = r.clicks["kind"].to_numpy()[far]
    assert kinds.size > 0, "the fixture should produce detectable in-flight clicks"
    assert np.all(kinds == "bead")
    _, missed, false = match(r.impacts["t_s"], imp)
    assert missed == 0 and false == 0


def test_reference_phase(result, period2_trace):
    tr = period2_trace
    expected = (tr.drive_phase_rad + 2 * np.pi * tr.frequency_hz * tr.t0_s) % (2 * np.pi)
    assert result.phase_source == "reference"
    assert abs(np.angle(np.exp(1j * (result.phase_offset_rad - expected)))) < 2e-3
    ph = (2 * np.pi * F_HZ * period2_trace.impact_onsets_s + expected) % (2 * np.pi)
    d = np.angle(np.exp(1j * (result.impacts["phase_rad"].to_numpy() - ph)))
    assert np.max(np.abs(d)) < 2 * np.pi * F_HZ * 50e-6


def test_inelastic_phase_fit_exact():
    t, _ = inelastic_block_landings(F_HZ, A_MM, 1.5, drive_phase_rad=2.2)
    phi, rms = fit_inelastic_phase(t, F_HZ, GAMMA)
    assert abs(np.angle(np.exp(1j * (phi - 2.2)))) < 1e-6 and rms < 1e-9


def test_inelastic_phase_from_trace(run_dir, period2_trace):
    r = analyse_run(run_dir, drive_channel=None)
    tr = period2_trace
    expected = (tr.drive_phase_rad + 2 * np.pi * tr.frequency_hz * tr.t0_s) % (2 * np.pi)
    assert r.phase_source == "inelastic-fit"
    assert abs(np.angle(np.exp(1j * (r.phase_offset_rad - expected)))) < 0.02


def test_result_objects(result):
    assert "impacts" in repr(result)
    s = result.summary()
    for section in ("[trace]", "[impacts]", "[flight times]"):
        assert section in s
    df = result.to_frame()
    assert list(df.columns[:2]) == ["t_s", "phase_rad"] and "t_fl_s" in df
    d = result.to_dict()
    for k in ("sample_rate_hz", "duration_s", "impacts", "flight_time_mean_s",
              "flight_time_std_s", "flight_times_s", "branches_s"):
        assert k in d


def test_bifurcation_diagram(result):
    diag = bifurcation_diagram([result, result])
    assert list(diag.columns) == ["gamma", "branch_s", "period", "source"]
    assert len(diag) == 2 * result.branches_s.size
    assert np.allclose(diag["gamma"], GAMMA)


def test_errors(run_dir, tmp_path):
    with pytest.raises(InputError, match="no microphone trace"):
        (tmp_path / "experiment.toml").write_text((run_dir / "experiment.toml").read_text())
        analyse_run(tmp_path)
    tr = open_trace(run_dir / "mic.wav")
    with pytest.raises(ParameterError, match="drive_channel: .* has channels 0..1, got 5"):
        analyse_trace(tr, frequency_hz=F_HZ, drive_channel=5)
    with pytest.raises(ParameterError, match="phase: expected one of"):
        analyse_trace(tr, frequency_hz=F_HZ, phase="guess")
    with pytest.raises(ParameterError, match="gap_s: give the chatter gap or the drive"):
        analyse_trace(tr)


def test_matched_filter_pass_finds_the_weak_branch(tmp_path):
    """At 13 dB the weaker landings of the period-2 state fall below the first pass's
    threshold; the matched-filter pass recovers every one, and nothing else."""
    from beadcol.acoustics.synthetic import block_collisions, synthesize_trace
    rng = np.random.default_rng(21)
    log = block_collisions(F_HZ, A_MM, 2.5, inflight_clicks=0.5, drive_phase_rad=0.7, rng=rng)
    tr = synthesize_trace(log.t_s, log.pair, log.v_rel_m_s, frequency_hz=F_HZ, amplitude_mm=A_MM,
                          snr_db=13.0, drive_phase_rad=0.7, rng=rng)
    d = tr.write_run(tmp_path)
    _, missed1, _ = match(analyse_run(d, second_pass=False).impacts["t_s"], tr.impact_onsets_s)
    assert missed1 > 10
    err, missed, false = match(analyse_run(d).impacts["t_s"], tr.impact_onsets_s)
    assert missed == 0 and false == 0
    assert np.sqrt(np.mean(err ** 2)) < 10e-6


def test_phase_helpers():
    from beadcol.acoustics.flight_times import _phase_cover, _phase_distance
    ph = np.sort(np.array([0.01, 3.0, 6.27]))
    np.testing.assert_allclose(_phase_distance(np.array([0.0, 3.1, 1.5]), ph),
                               [0.01, 0.1, 1.49], atol=1e-12)
    # windows of +-0.05 about 3 phases, two of them overlapping across 2 pi
    gap = 0.01 + 2 * np.pi - 6.27
    assert _phase_cover(ph, 0.05) == pytest.approx((0.2 + gap) / (2 * np.pi))


def test_strike_time_follows_the_microphone_model(run_dir, result, period2_trace):
    """The absolute timing comes from the model of the recording chain: a microphone
    assumed to cut at 10 kHz instead of 20 kHz (about twice the group delay) moves every
    impact earlier by the difference, ~9 us; T_fl does not change."""
    r = analyse_run(run_dir, mic_band_hz=(20.0, 10_000.0))
    d = r.impacts["t_s"].to_numpy() - result.impacts["t_s"].to_numpy()
    assert np.all(d < -5e-6) and np.all(d > -15e-6)
    np.testing.assert_allclose(r.flight_times_s, result.flight_times_s, atol=1e-9)
    with pytest.raises(ParameterError, match="mic_band_hz: expected"):
        analyse_run(run_dir, mic_band_hz=(20.0, 10.0))


def test_first_pass_complete_only_when_nothing_can_be_missing():
    """The skip of the drive-locked pass: periodic T_fl, margin above the threshold and
    every fold phase covered.  One missed landing breaks the period; a branch missed
    whole keeps it, but leaves its fold phase without impacts."""
    import pandas as pd
    from types import SimpleNamespace
    from beadcol.acoustics.flight_times import _first_pass_complete
    from beadcol.acoustics.onsets import OnsetParams
    f = 25.0
    land = np.sort(np.concatenate([np.arange(40) * 2 / f + 0.18 / f,   # phase 0.18, even cycles
                                   np.arange(40) * 2 / f + 0.98 / f]))  # phase 0.98
    on = SimpleNamespace(params=OnsetParams())

    def complete(t, amp=1.0, score=400.0, phases=(0.18, 0.98)):
        clicks = pd.DataFrame({"t_s": t, "amplitude": np.full(t.size, amp),
                               "score": np.full(t.size, score)})
        return _first_pass_complete(clicks, np.arange(t.size), on, 0.01 / f,
                                    np.asarray(phases), 0.0, f)

    assert complete(land)
    assert not complete(np.delete(land, 17))                 # one landing missed
    assert not complete(land[1::2])                          # a branch missed whole ...
    assert complete(land[1::2], phases=(0.98,))              # ... seen only in the fold
    # weakest impact within 1.5x of the amplitude at the threshold (a = amp sqrt(10 / score))
    assert not complete(land, score=20.0)


def test_microphone_band_from_experiment_toml(tmp_path):
    """A lab microphone cutting at 8 kHz (the forward model renders it; its run folder
    says so in ``[microphone] band_low_hz / band_high_hz``): the analysis reads the band
    and times the impacts to the truth; told the default 20 kHz band instead, every
    impact comes out later by the group-delay difference (T_fl unchanged)."""
    from beadcol.acoustics.synthetic import block_collisions, synthesize_trace
    from beadcol.common.runfolder import read_experiment
    rng = np.random.default_rng(3)
    log = block_collisions(F_HZ, A_MM, 2.0, drive_phase_rad=0.3, rng=rng)
    tr = synthesize_trace(log.t_s, log.pair, log.v_rel_m_s, frequency_hz=F_HZ, amplitude_mm=A_MM,
                          snr_db=30.0, drive_phase_rad=0.3, mic_band_hz=(50.0, 8000.0), rng=rng)
    d = tr.write_run(tmp_path / "r")
    exp = read_experiment(d)
    assert (exp.mic_band_low_hz, exp.mic_band_high_hz) == (50.0, 8000.0)
    told = analyse_run(d)
    err, missed, false = match(told.impacts["t_s"], tr.impact_onsets_s)
    assert (missed, false) == (0, 0)
    assert abs(np.median(err)) < 6e-6 and np.sqrt(np.mean(err ** 2)) < 10e-6
    default = analyse_run(d, mic_band_hz=(20.0, 20_000.0))
    shift = default.impacts["t_s"].to_numpy() - told.impacts["t_s"].to_numpy()
    assert np.all(shift > 5e-6)
    np.testing.assert_allclose(default.flight_times_s, told.flight_times_s, atol=1e-9)


def test_microphone_band_bad_keys(tmp_path, period2_trace):
    d = period2_trace.write_run(tmp_path / "r")
    toml = (d / "experiment.toml").read_text()
    (d / "experiment.toml").write_text(toml.replace("[microphone]",
                                                    "[microphone]\nband_low_hz = 30000.0"))
    with pytest.raises(InputError, match=r"experiment.toml: 'microphone.band_low_hz' must be below"):
        analyse_run(d)
    (d / "experiment.toml").write_text(toml.replace("[microphone]",
                                                    "[microphone]\nband_high_hz = -5"))
    with pytest.raises(InputError, match=r"'microphone.band_high_hz' must be > 0"):
        analyse_run(d)


def test_conditioned_windows_partial(rng):
    """Windows leaving the trace (``partial=True``): what lies inside, filtered as the
    whole padded window is (run-in before the trace = its first sample, past its end =
    its last), zero outside; windows inside are the usual ones; without ``partial``,
    leaving windows are all zero."""
    from scipy.signal import sosfilt
    from beadcol.acoustics.flight_times import conditioned_windows
    from beadcol.acoustics.onsets import _band_sos
    fs, n = 50_000.0, 20_000
    x = 0.2 + rng.standard_normal(n)
    get = lambda a, b: x[a:b]
    sos = _band_sos(fs, 1000.0, None)
    starts = np.array([-40, -3, 500, n - 30, n + 5], np.int64)
    L, lead = 80, 256
    w, ok = conditioned_windows(get, n, sos, starts, L, lead, partial=True)
    assert ok.tolist() == [False, False, True, False, False]
    for i, s0 in enumerate(starts):
        q = s0 - lead + np.arange(lead + L)
        raw = x[np.clip(q, 0, n - 1)].astype(float)
        raw -= raw[:lead].mean()
        ref = sosfilt(sos, raw)[lead:]
        inside = (s0 + np.arange(L) >= 0) & (s0 + np.arange(L) < n)
        ref[~inside] = 0.0
        np.testing.assert_allclose(w[i], ref, rtol=0, atol=1e-9)
    w0, _ = conditioned_windows(get, n, sos, starts, L, lead)
    np.testing.assert_array_equal(w0[~ok], 0.0)
    np.testing.assert_allclose(w0[ok], w[ok], rtol=0, atol=0)
