"""Reading microphone traces: WAV files and oscilloscope CSV exports, in chunks.

:func:`open_trace` returns a :class:`TraceReader` that knows the sample rate, the
number of samples and channels, and hands out blocks of samples
(:meth:`TraceReader.iter_chunks`, :meth:`TraceReader.read`) so that long
recordings are analysed with bounded memory.

WAV
    RIFF/WAVE, integer PCM of 8 (unsigned), 16, 24 or 32 bits, IEEE float of 32 or
    64 bits, ``WAVE_FORMAT_EXTENSIBLE``; any number of channels.  Integer samples
    are scaled to full scale (-1 <= x < 1, unit ``"FS"``); float samples are taken
    as they are.  The file is memory-mapped, never read whole.
CSV (oscilloscope exports)
    Delimiter ``,`` ``;`` tab or blanks; any number of header lines before the
    numeric block.  Recognised layouts: a time column followed by one column per
    channel (generic, Keysight/Agilent ``x-axis``, PicoScope with a units row such
    as ``(ms),(mV)``, LeCroy ``Time,Ampl``, Tektronix MSO/DPO ``TIME,CH1``);
    Tektronix TDS (metadata in columns 1-3, time and volts in columns 4-5); Rigol
    (``X,CH1,Start,Increment`` then a sample index column).  Without a time
    column the sample rate comes from ``experiment.toml``.  Unit ``"V"``.
"""
from __future__ import annotations

import io
import logging
import re
import struct
import sys
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np

from beadcol.common.errors import InputError, ParameterError

log = logging.getLogger(__name__)

DEFAULT_CHUNK_SAMPLES = 1 << 20

_WAVE_FORMAT_PCM = 1
_WAVE_FORMAT_IEEE_FLOAT = 3
_WAVE_FORMAT_EXTENSIBLE = 0xFFFE


@dataclass
class TraceReader:
    """An open recording: metadata plus chunked access to its samples.

    Attributes
    ----------
    path : Path
    sample_rate_hz : float
    n_samples : int
        Samples per channel.
    n_channels : int
    unit : str
        ``"FS"`` (fraction of full scale, integer WAV), ``"V"`` (CSV) or ``"1"``
        (float WAV).
    t0_s : float
        Time of the first sample (s); 0 for WAV, the CSV time column otherwise.
    format : str
        ``"wav"`` or the recognised CSV layout.
    full_scale : float or None
        Magnitude of the largest representable sample (integer WAV: 1.0), used to
        flag clipping; ``None`` when unknown.
    """

    path: Path
    sample_rate_hz: float
    n_samples: int
    n_channels: int
    unit: str
    t0_s: float = 0.0
    format: str = "wav"
    full_scale: float | None = None
    bits: int | None = None
    _loader: object = field(default=None, repr=False)
    _channel_loader: object = field(default=None, repr=False)
    _caches: dict = field(default_factory=dict, repr=False)

    @property
    def duration_s(self) -> float:
        """Length of the recording (s)."""
        return self.n_samples / self.sample_rate_hz

    def read(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Samples ``[start, stop)`` of every channel, float64, shape (n, n_channels)."""
        stop = self.n_samples if stop is None else min(int(stop), self.n_samples)
        start = max(0, int(start))
        if stop <= start:
            return np.zeros((0, self.n_channels))
        return self._loader(start, stop)

    def read_channel(self, channel: int, start: int = 0, stop: int | None = None,
                     step: int = 1, out: np.ndarray | None = None) -> np.ndarray:
        """Samples ``start, start + step, ... < stop`` of one channel, float64, shape (n,)
        (no other channel, and of a WAV no skipped sample, is decoded).  ``out``: a
        float64 array of that shape to decode into (returned)."""
        stop = self.n_samples if stop is None else min(int(stop), self.n_samples)
        start = max(0, int(start))
        step = int(step)
        if step < 1:
            raise ParameterError(f"step: expected an integer >= 1, got {step!r}")
        m = max(0, (stop - start + step - 1) // step)
        if out is not None and (out.shape != (m,) or out.dtype != np.float64):
            raise ParameterError(f"out: expected a float64 array of shape ({m},), got "
                                 f"{out.dtype} {out.shape}")
        if stop <= start:
            return np.zeros(0) if out is None else out
        if self._channel_loader is not None:
            return self._channel_loader(start, stop, channel, step, out)
        x = np.ascontiguousarray(self._loader(start, stop)[::step, channel])
        if out is None:
            return x
        out[:] = x
        return out

    def channel_getter(self, channel: int, block: int = DEFAULT_CHUNK_SAMPLES):
        """A shared ``get(start, stop)`` over one channel that keeps the last block read
        (:class:`BlockCache`), so the passes of an analysis read the file once."""
        key = (int(channel), int(block))
        if key not in self._caches:
            self._caches[key] = BlockCache(self, channel, block)
        return self._caches[key]

    def iter_chunks(self, chunk_samples: int = DEFAULT_CHUNK_SAMPLES, overlap: int = 0
                    ) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(start, block)``: blocks of ``chunk_samples`` plus ``overlap`` more.

        ``block`` holds samples ``[start, start + chunk_samples + overlap)`` (shorter
        at the end); consecutive ``start`` differ by ``chunk_samples``.
        """
        if chunk_samples < 1 or overlap < 0:
            raise ParameterError(f"chunk_samples must be >= 1 and overlap >= 0, got "
                                 f"{chunk_samples}, {overlap}")
        for start in range(0, self.n_samples, chunk_samples):
            yield start, self.read(start, start + chunk_samples + overlap)

    def summary(self) -> str:
        return (f"{self.path.name}: {self.format}, {self.n_channels} channel(s), "
                f"{self.sample_rate_hz:g} Hz, {self.n_samples} samples ({self.duration_s:.3f} s), "
                f"unit {self.unit}")


_BLOCKS = threading.local()  # per thread: float64 block buffers for reuse
_MAX_POOLED = 2  # (a block is at most chunk + 8192 samples: <= 2 x 8.5 MB kept per thread)


def _refs(bufs: list, i: int) -> int:
    return sys.getrefcount(bufs[i])


_IDLE_REFS = _refs([np.empty(1)], 0)  # the count of a buffer only the pool holds


def _block_buffer(n: int) -> np.ndarray:
    """A float64 buffer of ``n`` samples from this thread's pool: one that nothing
    outside the pool references any more (no block cache, no view of it: its
    reference count says so), else a new one (pooled; at most ``_MAX_POOLED``, the
    oldest idle one dropped).  A fresh multi-MB array costs its page faults on every
    analysis -- about as long as decoding the samples into it."""
    bufs = getattr(_BLOCKS, "bufs", None)
    if bufs is None:
        bufs = _BLOCKS.bufs = []
    for i in range(len(bufs)):
        if bufs[i].size == n and _refs(bufs, i) == _IDLE_REFS:
            return bufs[i]
    buf = np.empty(n)
    if len(bufs) >= _MAX_POOLED:
        idle = [i for i in range(len(bufs)) if _refs(bufs, i) == _IDLE_REFS]
        if not idle:
            return buf  # (not pooled)
        del bufs[idle[0]]
    bufs.append(buf)
    return buf


class BlockCache:
    """``get(start, stop)`` over one channel of a trace, keeping the last block read.

    Requests inside the kept block are slices of it; others read a new block of at
    least ``block`` samples, so memory stays bounded by the block size.  Blocks are
    decoded into per-thread buffers that are reused once nothing refers to them.
    """

    def __init__(self, trace: TraceReader, channel: int, block: int):
        # (the trace keeps its caches, so a cache holds the trace's loaders, not the
        # trace: no reference cycle, and trace, cache and block are freed -- the buffer
        # reusable -- as soon as the trace is dropped, not at a later garbage collection)
        self.n_samples = trace.n_samples
        self._chan, self._load = trace._channel_loader, trace._loader
        self.channel, self.block = int(channel), int(block)
        self.a, self.x = 0, np.zeros(0)

    def _read(self, a: int, b: int, out: np.ndarray) -> np.ndarray:
        if self._chan is not None:
            return self._chan(a, b, self.channel, 1, out)
        out[:] = self._load(a, b)[:, self.channel]
        return out

    def __call__(self, a: int, b: int) -> np.ndarray:
        a, b = max(0, int(a)), min(self.n_samples, int(b))
        if not (self.a <= a and b <= self.a + self.x.size):
            self.a = a
            stop = min(self.n_samples, max(b, a + self.block))
            self.x = np.zeros(0)  # (the old block's buffer may be reused now)
            self.x = self._read(a, stop, _block_buffer(max(0, stop - a))) if stop > a \
                else np.zeros(0)
        return self.x[a - self.a:b - self.a]


def open_trace(path: str | Path, *, sample_rate_hz: float | None = None) -> TraceReader:
    """Open a microphone trace (``.wav`` or ``.csv``) for chunked reading.

    Parameters
    ----------
    path : path
        The recording.
    sample_rate_hz : float, optional
        Needed for a CSV file without a time column (and without a Rigol
        ``Increment``); for a WAV or a timed CSV it must agree with the file
        within 0.1 % if given.

    Returns
    -------
    TraceReader

    Raises
    ------
    InputError
        Missing, empty, truncated or malformed file (the message names it).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise InputError(f"{path}: empty file")
    if sample_rate_hz is not None and not (np.isfinite(sample_rate_hz) and sample_rate_hz > 0):
        raise ParameterError(f"sample_rate_hz: expected a finite value > 0, got {sample_rate_hz!r}")
    suffix = path.suffix.lower()
    if suffix == ".wav":
        reader = _open_wav(path)
    elif suffix in (".csv", ".txt", ".dat"):
        reader = _open_csv(path, sample_rate_hz)
    else:
        raise InputError(f"{path}: unknown trace format {suffix!r}; expected .wav or .csv")
    if sample_rate_hz is not None and abs(reader.sample_rate_hz / sample_rate_hz - 1) > 1e-3:
        raise InputError(f"{path}: the file says {reader.sample_rate_hz:g} Hz but "
                         f"experiment.toml says sample_rate_hz = {sample_rate_hz:g}")
    if reader.n_samples < 2:
        raise InputError(f"{path}: holds {reader.n_samples} sample(s); need at least 2")
    log.info("%s", reader.summary())
    return reader


# --------------------------------------------------------------------------------------
# WAV
# --------------------------------------------------------------------------------------
def _open_wav(path: Path) -> TraceReader:
    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(12)
        if len(head) < 12 or head[:4] not in (b"RIFF", b"RIFX") or head[8:12] != b"WAVE":
            raise InputError(f"{path}: not a RIFF/WAVE file")
        if head[:4] == b"RIFX":
            raise InputError(f"{path}: big-endian RIFX WAV is not supported; convert to RIFF")
        fmt = None
        data_off = data_len = None
        pos = 12
        while pos + 8 <= size:
            fh.seek(pos)
            cid, clen = struct.unpack("<4sI", fh.read(8))
            if cid == b"fmt ":
                raw = fh.read(clen)
                if len(raw) < 16:
                    raise InputError(f"{path}: truncated 'fmt ' chunk")
                tag, nch, rate, _, align, bits = struct.unpack("<HHIIHH", raw[:16])
                if tag == _WAVE_FORMAT_EXTENSIBLE:
                    if len(raw) < 40:
                        raise InputError(f"{path}: truncated WAVE_FORMAT_EXTENSIBLE header")
                    tag = struct.unpack("<H", raw[24:26])[0]
                fmt = (tag, nch, rate, align, bits)
            elif cid == b"data":
                data_off, data_len = pos + 8, clen
                break
            pos += 8 + clen + (clen & 1)
    if fmt is None:
        raise InputError(f"{path}: no 'fmt ' chunk; not a valid WAV file")
    if data_off is None:
        raise InputError(f"{path}: no 'data' chunk; the file is truncated or not a WAV file")
    tag, nch, rate, align, bits = fmt
    if nch < 1 or rate <= 0 or align <= 0:
        raise InputError(f"{path}: bad WAV header (channels {nch}, rate {rate}, block {align})")
    if tag == _WAVE_FORMAT_PCM and bits in (8, 16, 24, 32):
        kind = "int"
    elif tag == _WAVE_FORMAT_IEEE_FLOAT and bits in (32, 64):
        kind = "float"
    else:
        raise InputError(f"{path}: unsupported WAV encoding (format tag {tag}, {bits} bits); "
                         "expected PCM 8/16/24/32 bit or IEEE float 32/64 bit")
    width = bits // 8
    if align != width * nch:
        raise InputError(f"{path}: block align {align} does not match {nch} x {bits} bits")
    available = size - data_off
    if data_len > available:
        raise InputError(f"{path}: truncated: the data chunk announces {data_len} bytes, "
                         f"the file holds {available}")
    n = data_len // align
    if n == 0:
        raise InputError(f"{path}: the data chunk holds no samples")
    mm = np.memmap(path, dtype=np.uint8, mode="r", offset=data_off, shape=(n * align,))

    def load(start: int, stop: int) -> np.ndarray:
        return _decode(np.asarray(mm[start * align: stop * align]), stop - start)

    def _decode(flat: np.ndarray, m: int) -> np.ndarray:
        raw = flat.reshape(m, nch, width)
        start, stop = 0, m
        if kind == "float":
            x = raw.reshape(-1).view("<f4" if bits == 32 else "<f8").reshape(stop - start, nch)
            return x.astype(np.float64)
        if bits == 8:
            return (raw[..., 0].astype(np.float64) - 128.0) / 128.0
        if bits == 24:
            v = (raw[..., 0].astype(np.int32) | (raw[..., 1].astype(np.int32) << 8)
                 | (raw[..., 2].astype(np.int32) << 16))
            v = np.where(v >= 1 << 23, v - (1 << 24), v)
            return v.astype(np.float64) / float(1 << 23)
        dt = "<i2" if bits == 16 else "<i4"
        x = raw.reshape(-1).view(dt).reshape(stop - start, nch)
        return x.astype(np.float64) / float(1 << (bits - 1))

    def load_channel(start: int, stop: int, ch: int, step: int = 1,
                     out: np.ndarray | None = None) -> np.ndarray:
        if kind == "int" and bits in (8, 16):
            # one numba loop over the frames (no strided float copies)
            from beadcol.acoustics import _kernels as k
            if out is None:
                out = np.empty((stop - start + step - 1) // step)
            raw = np.asarray(mm[start * align: stop * align])
            (k._decode_u8_channel if bits == 8 else k._decode_i16_channel)(raw, nch, ch, step, out)
            return out
        if step > 1:
            # decode only the kept frames: the byte rows of every step-th frame
            rows = np.ascontiguousarray(
                np.asarray(mm[start * align: stop * align]).reshape(stop - start, align)[::step])
            x = _decode(rows.reshape(-1), rows.shape[0])[:, ch]
        else:
            x = load(start, stop)[:, ch]
        if out is None:
            return np.ascontiguousarray(x)
        out[:] = x
        return out

    return TraceReader(path=path, sample_rate_hz=float(rate), n_samples=int(n), n_channels=nch,
                       unit="FS" if kind == "int" else "1", format="wav",
                       full_scale=1.0 if kind == "int" else None, bits=bits, _loader=load,
                       _channel_loader=load_channel)


def write_wav(path: str | Path, samples: np.ndarray, sample_rate_hz: float, *, bits: int = 16
              ) -> Path:
    """Write ``samples`` (n,) or (n, channels), in full-scale units, as integer PCM WAV.

    Values are rounded to ``bits`` (8, 16, 24 or 32) and saturate at full scale.
    Written atomically.
    """
    from beadcol.common.tables import atomic_path
    x = np.asarray(samples, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if bits not in (8, 16, 24, 32):
        raise ParameterError(f"bits: expected 8, 16, 24 or 32, got {bits!r}")
    q = float(1 << (bits - 1))
    v = np.clip(np.round(x * q), -q, q - 1).astype(np.int64)
    n, nch = v.shape
    if bits == 8:
        data = (v + 128).astype(np.uint8).tobytes()
    elif bits == 16:
        data = v.astype("<i2").tobytes()
    elif bits == 32:
        data = v.astype("<i4").tobytes()
    else:
        u = (v & 0xFFFFFF).astype("<u4").view(np.uint8).reshape(n, nch, 4)[..., :3]
        data = np.ascontiguousarray(u).tobytes()
    width = bits // 8
    hdr = struct.pack("<4sI4s4sIHHIIHH4sI", b"RIFF", 36 + len(data), b"WAVE", b"fmt ", 16,
                      _WAVE_FORMAT_PCM, nch, int(round(sample_rate_hz)),
                      int(round(sample_rate_hz)) * nch * width, nch * width, bits,
                      b"data", len(data))
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(hdr)
            fh.write(data)
            if len(data) & 1:
                fh.write(b"\0")
    return path


# --------------------------------------------------------------------------------------
# CSV
# --------------------------------------------------------------------------------------
_NUM = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")
_TIME_UNITS = {"s": 1.0, "sec": 1.0, "second": 1.0, "seconds": 1.0, "ms": 1e-3, "us": 1e-6,
               "µs": 1e-6, "μs": 1e-6, "ns": 1e-9}
_VOLT_UNITS = {"v": 1.0, "volt": 1.0, "volts": 1.0, "mv": 1e-3, "uv": 1e-6, "µv": 1e-6, "kv": 1e3}
_HEAD_LINES = 200


def _split(line: str, delim: str | None) -> list[str]:
    parts = line.strip().split(delim) if delim else line.split()
    return [p.strip().strip('"').strip() for p in parts]


def _is_num(s: str) -> bool:
    return bool(_NUM.match(s))


def _open_csv(path: Path, sample_rate_hz: float | None) -> TraceReader:
    with open(path, "r", errors="replace") as fh:
        head = [fh.readline() for _ in range(_HEAD_LINES)]
    head = [h for h in head if h != ""]
    if not head:
        raise InputError(f"{path}: empty file")
    # delimiter: the one that gives >= 2 numeric fields on most of the last head lines
    tail = [h for h in head[-20:] if h.strip()]
    delim = None
    for d in (",", ";", "\t", None):
        if tail and all(len([p for p in _split(h, d) if p]) >= 2 for h in tail):
            delim = d
            break
    else:
        if tail and all(_is_num(h.strip().strip(",;")) for h in tail):
            delim = ","  # a single column of samples
        else:
            raise InputError(f"{path}: cannot find a delimited numeric block (expected columns "
                             "separated by ',', ';', tab or blanks)")

    def numeric_cols(line):
        parts = _split(line, delim)
        return [i for i, p in enumerate(parts) if p and _is_num(p)], parts

    # first data line: from it on, the numeric columns stay the same for 5 lines
    first = None
    for i in range(len(head)):
        cols, _ = numeric_cols(head[i])
        if len(cols) < 1:
            continue
        nxt = [numeric_cols(h)[0] for h in head[i + 1: i + 6] if h.strip()]
        if nxt and all(c == cols for c in nxt) and len(cols) >= 1:
            first = i
            break
        if not nxt and i == len(head) - 1:
            first = i
    if first is None:
        raise InputError(f"{path}: no block of numeric rows found in the first {_HEAD_LINES} lines")
    header = [_split(h, delim) for h in head[:first] if h.strip()]
    cols, parts = numeric_cols(head[first])
    ncols = len(parts)
    lower = [[p.lower() for p in row] for row in header]

    layout = "generic"
    time_col: int | None = None
    t_scale = 1.0
    v_scale = 1.0
    start_s = None
    incr_s = None
    data_cols = list(cols)
    # Tektronix TDS: 5-6 columns, metadata in the first three, e.g. 'Record Length,2500,Points,t,v'
    tds = any(row and row[0].startswith("record length") for row in lower) or (
        ncols >= 5 and parts[0] == "" and cols[:2] == [3, 4])
    if tds:
        layout = "tektronix-tds"
        time_col, data_cols = 3, [c for c in cols if c >= 4]
        # the metadata rows carry samples in columns 4-5 too
        for i, h in enumerate(head):
            hp = _split(h, delim)
            if len(hp) > 4 and _is_num(hp[3]) and _is_num(hp[4]):
                first = i
                break
    elif any(len(r) >= 4 and r[0] == "x" and "increment" in r for r in lower):
        layout = "rigol"
        for r_names, r_vals in zip(lower, header[1:] + [parts]):
            if "start" in r_names and "increment" in r_names:
                try:
                    start_s = float(r_vals[r_names.index("start")])
                    incr_s = float(r_vals[r_names.index("increment")])
                except (ValueError, IndexError):
                    raise InputError(f"{path}: Rigol header without numeric Start/Increment") from None
                break
        time_col = None
        data_cols = [c for c in cols if c >= 1 and c < len(lower[0]) and lower[0][c].startswith("ch")]
        if not data_cols:
            data_cols = [c for c in cols if c >= 1][:1]
    else:
        def is_units(row):
            vals = [q.strip("()") for q in row if q]
            return bool(vals) and all(q in _TIME_UNITS or q in _VOLT_UNITS for q in vals)

        names = None
        for row in reversed(lower):
            if len(row) >= len(cols) and any(re.search(r"[a-z]", q) for q in row) \
                    and not is_units(row):
                names = row
                break
        units_row = None
        if names is not None:
            idx = len(lower) - 1 - lower[::-1].index(names)
            if idx + 1 < len(lower) and is_units(lower[idx + 1]):
                units_row = lower[idx + 1]
                layout = "keysight" if names[0] == "x-axis" else "picoscope" if any(
                    "(" in q for q in units_row) else "generic"
        first_name = names[cols[0]] if names is not None and cols[0] < len(names) else ""
        if names is not None and re.match(r"^(time|x-axis|t|second|s|sec)\b", first_name):
            time_col = cols[0]
            data_cols = cols[1:]
            if layout == "generic" and any(r and r[0].startswith("lecroy") for r in lower):
                layout = "lecroy"
        elif names is None and len(cols) >= 2:
            time_col = cols[0]
            data_cols = cols[1:]
        elif names is not None and re.match(r"^(index|sample|no\.?|n)$", first_name):
            time_col = None
            data_cols = cols[1:]
        elif names is None and len(cols) == 1:
            time_col = None
        if units_row is not None and time_col is not None:
            u = units_row[time_col].strip("()") if time_col < len(units_row) else "s"
            t_scale = _TIME_UNITS.get(u, 1.0)
            if data_cols and data_cols[0] < len(units_row):
                v_scale = _VOLT_UNITS.get(units_row[data_cols[0]].strip("()"), 1.0)
    if not data_cols:
        raise InputError(f"{path}: found no voltage column in the numeric block")

    # count rows (fast, in binary), then load lazily
    n_rows = _count_rows(path, first)
    usecols = ([time_col] if time_col is not None else []) + data_cols
    stream = _CsvStream(path, first, delim, usecols)

    def load_rows(r0: int, r1: int) -> np.ndarray:
        return stream.rows(r0, r1)

    probe = load_rows(0, min(n_rows, 4096))
    if time_col is not None:
        t = probe[:, 0] * t_scale
        dt = np.diff(t)
        if dt.size < 1 or not np.all(dt > 0):
            raise InputError(f"{path}: the time column is not increasing")
        rate = 1.0 / np.median(dt)
        t0 = float(t[0])
        # time printed with few digits: allow 1 % jitter per step, no drift
        if np.max(np.abs(dt * rate - 1)) > 0.05:
            raise InputError(f"{path}: irregular sampling in the time column (steps from "
                             f"{dt.min():.3g} to {dt.max():.3g} s)")
        if n_rows > probe.shape[0]:
            last = load_rows(n_rows - 2, n_rows)[:, 0] * t_scale
            rate = (n_rows - 2 + 1) / (last[1] - t0) if last[1] > t0 else rate
    elif incr_s is not None:
        if not incr_s > 0:
            raise InputError(f"{path}: Rigol Increment must be > 0, got {incr_s}")
        rate = 1.0 / incr_s
        t0 = float(start_s or 0.0)
    else:
        if sample_rate_hz is None:
            raise InputError(f"{path}: no time column; set [microphone] sample_rate_hz in "
                             "experiment.toml")
        rate = float(sample_rate_hz)
        t0 = 0.0
    nt = 1 if time_col is not None else 0

    def load(start: int, stop: int) -> np.ndarray:
        return load_rows(start, stop)[:, nt:] * v_scale

    return TraceReader(path=path, sample_rate_hz=float(rate), n_samples=int(n_rows),
                       n_channels=len(data_cols), unit="V", t0_s=t0, format=f"csv/{layout}",
                       full_scale=None, _loader=load)


class _CsvStream:
    """Sequential, bounded-memory access to the numeric rows of a CSV file.

    Keeps one buffer of parsed rows; a request before the buffer restarts the
    parse from the top (the analysis reads forward, so this is rare).
    """

    def __init__(self, path: Path, skip: int, delim: str | None, usecols: list[int],
                 chunk_rows: int = 1 << 18):
        self.path, self.skip, self.delim, self.usecols = path, skip, delim, usecols
        self.chunk_rows = chunk_rows
        self._reset()

    def _reset(self):
        self._it = None
        self.buf = np.zeros((0, len(self.usecols)))
        self.buf_start = 0

    def _open(self):
        import pandas as pd
        self._it = pd.read_csv(self.path, sep=self.delim if self.delim else r"\s+", header=None,
                               skiprows=self.skip, usecols=self.usecols, chunksize=self.chunk_rows,
                               engine="c" if self.delim else "python", skip_blank_lines=True)

    def rows(self, r0: int, r1: int) -> np.ndarray:
        import pandas as pd
        if self._it is None or r0 < self.buf_start:
            self._reset()
            self._open()
        while self.buf_start + self.buf.shape[0] < r1:
            try:
                df = next(self._it)
            except StopIteration:
                break
            except (ValueError, pd.errors.ParserError) as exc:
                raise InputError(f"{self.path}: unreadable numeric rows ({exc})") from None
            try:
                arr = df.to_numpy(dtype=np.float64, na_value=np.nan)
            except (ValueError, TypeError):
                arr = df.apply(pd.to_numeric, errors="coerce").to_numpy(dtype=np.float64,
                                                                         na_value=np.nan)
            keep_from = max(0, r0 - self.buf_start)
            self.buf = np.concatenate((self.buf[keep_from:], arr))
            self.buf_start += keep_from
        out = self.buf[r0 - self.buf_start: r1 - self.buf_start]
        if out.shape[0] != r1 - r0 or not np.all(np.isfinite(out)):
            bad = np.flatnonzero(~np.all(np.isfinite(out), axis=1)) if out.size else np.zeros(0, int)
            row = r0 + (int(bad[0]) if bad.size else out.shape[0])
            raise InputError(f"{self.path}: line {self.skip + row + 1}: missing or non-numeric "
                             "value (truncated or damaged export?)")
        return out


def _count_rows(path: Path, skip: int) -> int:
    """Number of lines after the first ``skip``, not counting trailing blank lines."""
    n = 0
    with open(path, "rb") as fh:
        for _ in range(skip):
            fh.readline()
        last = b""
        while True:
            buf = fh.read(1 << 22)
            if not buf:
                break
            n += buf.count(b"\n")
            last = (last + buf)[-4096:]
    if last and not last.endswith(b"\n"):
        n += 1
    stripped = last.rstrip(b"\r\n\t ")
    trailing_blank = last[len(stripped):].count(b"\n") - (1 if last.endswith(b"\n") else 0)
    return max(0, n - max(0, trailing_blank))
