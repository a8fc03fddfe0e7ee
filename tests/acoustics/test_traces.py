"""beadcol.acoustics.traces: WAV of any bit depth / channel count, oscilloscope CSV layouts, chunks."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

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
    np.testing.assert_allclose(tr.read(), x, atol=1.0 / 2 ** (bits - 1))
    # a strided read of one channel: the same samples as every q-th of the full read
    for c in range(ch):
        for q in (1, 3, 7):
            np.testing.assert_array_equal(tr.read_channel(c, 17, 2999, step=q),
                                          tr.read()[17:2999:q, c])


def test_wav_float_and_extensible(tmp_path, rng):
    from scipy.io import wavfile
    x = _signal(rng).astype(np.float32)
    wavfile.write(tmp_path / "f.wav", 50000, x)
    tr = open_trace(tmp_path / "f.wav")
    np.testing.assert_array_equal(tr.read(), x.astype(np.float64))
    np.testing.assert_array_equal(tr.read_channel(1, 5, 2000, step=4), x[5:2000:4, 1])
    assert tr.unit == "1"


@given(chunk=st.integers(1, 700), overlap=st.integers(0, 50))
@settings(max_examples=25, deadline=None)
def test_chunks_cover_the_trace_exactly(tmp_path_factory, chunk, overlap):
    d = tmp_path_factory.mktemp("c")
    x = np.linspace(-0.5, 0.5, 2001)
    write_wav(d / "c.wav", x, 1000.0, bits=16)
    tr = open_trace(d / "c.wav")
    got = [blk[:chunk, 0] for _, blk in tr.iter_chunks(chunk, overlap)]
    starts = [s for s, _ in tr.iter_chunks(chunk, overlap)]
    assert starts == list(range(0, 2001, chunk))
    np.testing.assert_allclose(np.concatenate(got), tr.read()[:, 0])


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
    np.testing.assert_allclose(tr.read()[:, 0], v, atol=2e-6)
    np.testing.assert_allclose(tr.read(100, 300)[:, 0], v[100:300], atol=2e-6)


def test_csv_without_time_needs_rate(tmp_path):
    p = tmp_path / "mic.csv"
    p.write_text("\n".join(f"{x:.3f}" for x in np.sin(np.arange(50))) + "\n")
    with pytest.raises(InputError, match=r"mic\.csv: no time column; set \[microphone\] sample_rate_hz"):
        open_trace(p)
    assert open_trace(p, sample_rate_hz=1000.0).n_samples == 50


def test_csv_damaged_row_names_line(tmp_path):
    p = tmp_path / "mic.csv"
    lines = ["time,v"] + [f"{i / FS:.7e},{np.sin(i):.5f}" for i in range(40)]
    lines[30] = f"{29 / FS:.7e},oops"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"mic\.csv: line 31: missing or non-numeric"):
        open_trace(p).read()


def test_csv_rate_disagreement(tmp_path):
    p = tmp_path / "mic.csv"
    p.write_text("time,v\n" + "\n".join(f"{i / FS:.7e},0.1" for i in range(20)) + "\n")
    with pytest.raises(InputError, match="experiment.toml says sample_rate_hz = 50000"):
        open_trace(p, sample_rate_hz=50000.0)


@pytest.mark.parametrize("bits", [8, 16, 32])
def test_block_buffers_reused_only_when_nothing_refers_to_them(tmp_path, rng, bits):
    """A block cache decodes into pooled buffers: a buffer is reused by the next cache
    once the old cache and every view of its block are gone, never while a view of it
    lives (that view keeps its samples); the samples are the file's."""
    owner = lambda v: id(v.base if v.base is not None else v)
    x = rng.uniform(-0.9, 0.9, size=(30_000, 2))
    write_wav(tmp_path / "a.wav", x, 50_000.0, bits=bits)
    y = rng.uniform(-0.9, 0.9, size=(30_000, 2))
    write_wav(tmp_path / "b.wav", y, 50_000.0, bits=bits)
    ta, tb = open_trace(tmp_path / "a.wav"), open_trace(tmp_path / "b.wav")
    ref_a, ref_b = ta.read_channel(1), tb.read_channel(1)
    np.testing.assert_allclose(ref_a, x[:, 1], atol=2.0 / 2 ** (bits - 1))
    view = ta.channel_getter(1, 1 << 16)(0, 20_000)[100:]  # (block: the whole trace)
    keep, id_a = view.copy(), owner(view)
    ta._caches.clear()  # the cache is gone, the view is not
    got = tb.channel_getter(1, 1 << 16)(0, 30_000)
    id_b = owner(got)
    assert id_b != id_a  # (a's buffer is still in use)
    np.testing.assert_array_equal(view, keep)
    np.testing.assert_array_equal(got, ref_b)
    del view
    tb._caches.clear()
    again = open_trace(tmp_path / "a.wav").channel_getter(1, 1 << 16)(0, 30_000)
    assert owner(again) == id_a  # a's buffer (idle now; b's is still held by ``got``)
    np.testing.assert_array_equal(again, ref_a)
    np.testing.assert_array_equal(got, ref_b)
    with pytest.raises(Exception, match="out"):
        ta.read_channel(0, 0, 10, out=np.empty(3))
