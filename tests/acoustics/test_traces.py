"""beadcol.acoustics.traces: WAV of any bit depth / channel count, oscilloscope CSV layouts."""
from __future__ import annotations

import numpy as np
import pytest

from beadcol.acoustics.traces import open_trace, write_wav
from beadcol.common.errors import InputError


def _signal(rng, n=3000, ch=2):
    return np.clip(0.6 * rng.standard_normal((n, ch)) * 0.5, -0.99, 0.99)


@pytest.mark.parametrize("bits", [8, 16, 24, 32])
@pytest.mark.parametrize("ch", [1, 3])
def test_wav_int_roundtrip(tmp_path, rng, bits, ch):
    x = _signal(rng, ch=ch)
    write_wav(tmp_path / "a.wav", x, 48000.0, bits=bits)
    tr = open_trace(tmp_path / "a.wav")
    assert (tr.n_channels, tr.n_samples, tr.sample_rate_hz, tr.bits) == (ch, 3000, 48000.0, bits)
    assert tr.unit == "FS" and tr.full_scale == 1.0
    for c in range(ch):
        np.testing.assert_allclose(tr.read_channel(c), x[:, c], atol=1.0 / 2 ** (bits - 1))
        np.testing.assert_array_equal(tr.read_channel(c, 17, 2999), tr.read_channel(c)[17:2999])


@pytest.mark.parametrize("bits", [8, 16, 32])
def test_wav_int_samples_are_the_codes_over_full_scale(tmp_path, rng, bits):
    """Each PCM sample reads as its integer code over full scale, exactly (the codes
    read by scipy's WAV reader, written apart from ours)."""
    from scipy.io import wavfile
    write_wav(tmp_path / "a.wav", _signal(rng, ch=2), 48000.0, bits=bits)
    _, codes = wavfile.read(tmp_path / "a.wav")
    codes = codes.astype(np.int64) - (128 if bits == 8 else 0)
    tr = open_trace(tmp_path / "a.wav")
    for c in range(2):
        assert np.array_equal(tr.read_channel(c), codes[:, c] / float(1 << (bits - 1)))


def test_wav_float_and_extensible(tmp_path, rng):
    from scipy.io import wavfile
    x = _signal(rng).astype(np.float32)
    wavfile.write(tmp_path / "f.wav", 50000, x)
    tr = open_trace(tmp_path / "f.wav")
    for c in range(x.shape[1]):
        np.testing.assert_array_equal(tr.read_channel(c), x[:, c].astype(np.float64))
    np.testing.assert_array_equal(tr.read_channel(1, 5, 2000), x[5:2000, 1])
    assert tr.unit == "1"


def test_wav_truncated_empty_and_garbage(tmp_path, rng):
    write_wav(tmp_path / "a.wav", _signal(rng), 50000.0, bits=16)
    raw = (tmp_path / "a.wav").read_bytes()
    (tmp_path / "t.wav").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(InputError, match=r"t\.wav: truncated"):
        open_trace(tmp_path / "t.wav")
    (tmp_path / "e.wav").write_bytes(b"")
    with pytest.raises(InputError, match=r"e\.wav: empty file"):
        open_trace(tmp_path / "e.wav")
    (tmp_path / "g.wav").write_bytes(b"hello world, not a wav file")
    with pytest.raises(InputError, match=r"g\.wav: not a RIFF/WAVE file"):
        open_trace(tmp_path / "g.wav")
    with pytest.raises(InputError, match="no such file"):
        open_trace(tmp_path / "missing.wav")


FS = 10_000.0


def _csv_layouts(v):
    n = v.size
    t = np.arange(n) / FS - 0.01
    rows = lambda fmt: "\n".join(fmt(i) for i in range(n)) + "\n"
    return {
        "generic": "# exported\ntime,voltage\n" + rows(lambda i: f"{t[i]:.7e},{v[i]:.6f}"),
        "tektronix-mso": ("Model,MSO2024\nFirmware Version,1.0\n\nTIME,CH1\n"
                          + rows(lambda i: f"{t[i]:.7e},{v[i]:.6f}")),
        "tektronix-tds": "".join(
            (f"Record Length,{n},Points," if i == 0 else f"Sample Interval,{1 / FS:g},s," if i == 1
             else ",,,") + f"{t[i]:.7e},{v[i]:.6f},\n" for i in range(n)),
        "rigol": (f"X,CH1,Start,Increment,\nSequence,Volt,{t[0]:.6e},{1 / FS:.6e},\n"
                  + rows(lambda i: f"{i},{v[i]:.6e},")),
        "picoscope": ("Time,Channel A\n(ms),(mV)\n\n"
                      + rows(lambda i: f"{t[i] * 1e3:.6f},{v[i] * 1e3:.4f}")),
        "keysight": "x-axis,1\nsecond,Volt\n" + rows(lambda i: f"{t[i]:.7e},{v[i]:.6f}"),
        "semicolon": "Time;CH1\n" + rows(lambda i: f"{t[i]:.7e};{v[i]:.6f}"),
    }


@pytest.mark.parametrize("layout", list(_csv_layouts(np.zeros(3))))
def test_csv_layouts(tmp_path, rng, layout):
    v = np.round(rng.uniform(-1, 1, 600), 4)
    p = tmp_path / "mic.csv"
    p.write_text(_csv_layouts(v)[layout])
    tr = open_trace(p)
    assert tr.n_samples == 600 and tr.unit == "V"
    assert tr.sample_rate_hz == pytest.approx(FS, rel=1e-4)
    np.testing.assert_allclose(tr.read_channel(0), v, atol=2e-6)
    np.testing.assert_allclose(tr.read_channel(0, 100, 300), v[100:300], atol=2e-6)


def test_csv_without_time_needs_rate(tmp_path):
    p = tmp_path / "mic.csv"
    p.write_text("\n".join(f"{x:.3f}" for x in np.sin(np.arange(50))) + "\n")
    with pytest.raises(InputError, match=r"mic\.csv: no time column and no sample-rate header line; set \[microphone\] sample_rate_hz"):
        open_trace(p)
    assert open_trace(p, sample_rate_hz=1000.0).n_samples == 50


def test_csv_damaged_row_names_line(tmp_path):
    p = tmp_path / "mic.csv"
    lines = ["time,v"] + [f"{i / FS:.7e},{np.sin(i):.5f}" for i in range(40)]
    lines[30] = f"{29 / FS:.7e},oops"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"mic\.csv: line 31: missing or non-numeric"):
        open_trace(p)


def test_csv_rate_disagreement(tmp_path):
    p = tmp_path / "mic.csv"
    p.write_text("time,v\n" + "\n".join(f"{i / FS:.7e},0.1" for i in range(20)) + "\n")
    with pytest.raises(InputError, match=r"experiment.toml says \[microphone\] sample_rate_hz = 50000"):
        open_trace(p, sample_rate_hz=50000.0)




@pytest.mark.parametrize("time_name,volt_name,t_scale,v_scale", [
    ("time_s", "volts", 1.0, 1.0), ("t (s)", "V", 1.0, 1.0), ("Time [ms]", "CH1 (mV)", 1e3, 1e3),
    ("t/us", "mic_V", 1e6, 1.0), ("TIME", "Ampl", 1.0, 1.0), ("time", "voltage (V)", 1.0, 1.0)])
def test_csv_headers_with_units(tmp_path, rng, time_name, volt_name, t_scale, v_scale):
    """Column names carrying units: the time column is found and scaled, the rate is the
    time column's, and a stated [microphone] sample_rate_hz that agrees is accepted."""
    v = np.round(rng.uniform(-1, 1, 400), 4)
    t = np.arange(400) / 100_000.0
    p = tmp_path / "mic.csv"
    p.write_text(f"{time_name},{volt_name}\n"
                 + "".join(f"{ti * t_scale:.9g},{vi * v_scale:.6g}\n" for ti, vi in zip(t, v)))
    for rate in (None, 100_000.0):
        tr = open_trace(p, sample_rate_hz=rate)
        assert tr.n_channels == 1 and tr.sample_rate_hz == pytest.approx(100_000.0, rel=1e-6)
        np.testing.assert_allclose(tr.read_channel(0), v, atol=1e-6)


def test_csv_rate_from_header_line_or_experiment(tmp_path):
    """Without a time column the rate comes from a 'Sample Rate' header line or from
    experiment.toml's [microphone] sample_rate_hz."""
    v = np.sin(np.arange(300) * 0.1)
    p = tmp_path / "mic.csv"
    p.write_text("Model,X\nSample Rate,50000\nvolts\n" + "".join(f"{x:.5f}\n" for x in v))
    assert open_trace(p).sample_rate_hz == 50000.0
    q = tmp_path / "b.csv"
    q.write_text("volts\n" + "".join(f"{x:.5f}\n" for x in v))
    tr = open_trace(q, sample_rate_hz=100_000.0)
    assert tr.sample_rate_hz == 100_000.0 and tr.n_samples == 300
    np.testing.assert_allclose(tr.read_channel(0), np.round(v, 5))


def test_long_csv_rate_and_length(tmp_path):
    """A plain time,volts CSV longer than the parser's chunks: rate and length exact."""
    fs, n = 50_000.0, 400_000  # 8 s
    t = np.arange(n) / fs
    v = np.round(np.sin(2 * np.pi * 100 * t), 4)
    p = tmp_path / "mic.csv"
    with open(p, "w") as fh:
        fh.write("time,volts\n")
        np.savetxt(fh, np.column_stack([t, v]), fmt=["%.8f", "%.4f"], delimiter=",")
    tr = open_trace(p)
    assert tr.n_samples == n and tr.sample_rate_hz == pytest.approx(fs, rel=1e-7)
    assert tr.duration_s == pytest.approx(8.0, rel=1e-7)
    np.testing.assert_array_equal(tr.read_channel(0, n - 5), v[n - 5:])


@pytest.mark.parametrize("layout", ["time_s", "t_V", "tektronix", "rigol", "semicolon", "no_time"])
def test_lab_model_oscilloscope_exports_read_and_analysed(tmp_path, layout):
    """Every oscilloscope layout the lab forward model writes (Tektronix MDO key,value
    preamble, Rigol, decimal commas with ';', no time column) is read at its rate and
    length, and analysed to its true impact count."""
    import math
    from beadcol.acoustics import analyse_run, synthetic_lab as lab
    from beadcol.acoustics.synthetic import block_collisions
    f, gamma = 25.0, 4.1
    a_mm = gamma * 9.81 / (2 * math.pi * f) ** 2 * 1e3
    rng = np.random.default_rng(3)
    log = block_collisions(f, a_mm, 1.6, rng=rng)
    tr = lab.render_lab_trace(tmp_path / "r", log.t_s, np.where(log.pair == 0, "plate", "bead"),
                              log.v_rel_m_s, beads=10, bead_diameter_mm=3.0, frequency_hz=f,
                              amplitude_mm=a_mm, duration_s=1.5, sample_rate_hz=100_000,
                              snr_db=20.0, fmt="csv", bits=8, nuisances=lab.lab_case("clean"),
                              rng=rng, csv_layout=layout)
    t = open_trace(tmp_path / "r" / "mic.csv",
                   sample_rate_hz=100_000.0 if layout == "no_time" else None)
    assert t.sample_rate_hz == pytest.approx(100_000.0, rel=1e-9) and t.n_samples == 150_000
    assert analyse_run(tmp_path / "r").n_impacts == tr.impact_t_s.size
