"""Reading microphone traces: WAV files and oscilloscope CSV exports.

:func:`open_trace` returns a :class:`TraceReader`: sample rate, samples, channels,
unit, and the samples of one channel (:meth:`TraceReader.read_channel`).

WAV
    RIFF/WAVE, integer PCM of 8 (unsigned), 16, 24 or 32 bits, IEEE float of 32 or
    64 bits, ``WAVE_FORMAT_EXTENSIBLE``; any number of channels.  Integer samples
    are scaled to full scale (-1 <= x < 1, unit ``"FS"``), float samples taken as
    they are (unit ``"1"``).  The file is memory-mapped; only the channel asked
    for is decoded.
CSV (oscilloscope exports)
    Delimiter ``,`` ``;`` tab or blanks, any number of header lines before the
    numeric block.  Column names may carry units in every usual spelling
    (``time``, ``time_s``, ``t (s)``, ``Time [ms]``, ``t/us``; ``volts``, ``V``,
    ``CH1 (mV)``), or a units row may follow the names (Keysight ``x-axis``,
    PicoScope ``(ms),(mV)``).  Also Tektronix TDS (metadata in columns 1-3, time
    and volts in columns 4-5) and Rigol (``X,CH1,Start,Increment`` with a sample
    index column).  Without a time column the sample rate comes from a header line
    (``Sample Rate,50000``, ``Sample Interval,2e-05``, ``XIncrement``) or from
    ``experiment.toml`` (``[microphone] sample_rate_hz``, passed as
    ``sample_rate_hz``).  The whole numeric block is parsed at open (pandas' C
    parser); a damaged row is an error naming its line.  Unit ``"V"``.
"""
from __future__ import annotations

import logging
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from beadcol.common.errors import InputError, ParameterError

log = logging.getLogger(__name__)

__all__ = ["TraceReader", "open_trace", "write_wav"]

_WAVE_FORMAT_PCM = 1
_WAVE_FORMAT_IEEE_FLOAT = 3
_WAVE_FORMAT_EXTENSIBLE = 0xFFFE


@dataclass
class TraceReader:
    """An open recording: its metadata and access to its samples.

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
        Time of the first sample (s): 0 for WAV, the CSV's first time value.
    format : str
        ``"wav"`` or ``"csv/LAYOUT"``.
    full_scale : float or None
        Magnitude of the largest representable sample (integer WAV: 1), for
        flagging clipped samples; ``None`` when unknown.
    bits : int or None
        Bits per sample of a WAV.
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
    _channel: object = field(default=None, repr=False)

    @property
    def duration_s(self) -> float:
        """Length of the recording (s)."""
        return self.n_samples / self.sample_rate_hz

    def read_channel(self, channel: int = 0, start: int = 0, stop: int | None = None
                     ) -> np.ndarray:
        """Samples ``[start, stop)`` of one channel, float64, shape (n,)."""
        if not (isinstance(channel, (int, np.integer)) and 0 <= channel < self.n_channels):
            raise ParameterError(f"channel: {self.path} has channels 0..{self.n_channels - 1}, "
                                 f"got {channel!r}")
        stop = self.n_samples if stop is None else min(int(stop), self.n_samples)
        start = max(0, int(start))
        if stop <= start:
            return np.zeros(0)
        return self._channel(int(channel), start, stop)

    def summary(self) -> str:
        """One line: file, format, channels, rate, length, unit."""
        return (f"{self.path.name}: {self.format}, {self.n_channels} channel(s), "
                f"{self.sample_rate_hz:g} Hz, {self.n_samples} samples "
                f"({self.duration_s:.3f} s), unit {self.unit}")


def open_trace(path: str | Path, *, sample_rate_hz: float | None = None) -> TraceReader:
    """Open a microphone trace (``.wav`` or ``.csv``).

    Parameters
    ----------
    path : path
        The recording.
    sample_rate_hz : float, optional
        ``[microphone] sample_rate_hz`` of ``experiment.toml``: needed for a CSV file
        without a time column or a sample-rate header line; where the file states
        its rate, the two must agree within 0.1 %.

    Returns
    -------
    TraceReader

    Raises
    ------
    InputError
        Missing, empty, truncated or malformed file, or a rate disagreeing with
        ``sample_rate_hz`` (the message names the file).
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
                         f"experiment.toml says [microphone] sample_rate_hz = {sample_rate_hz:g}")
    if reader.n_samples < 2:
        raise InputError(f"{path}: holds {reader.n_samples} sample(s); need at least 2")
    log.info("%s", reader.summary())
    return reader


# --------------------------------------------------------------------------------------
# WAV
# --------------------------------------------------------------------------------------
def _wav_header(path: Path) -> tuple[tuple[int, int, int, int, int], int, int]:
    """``(tag, channels, rate, block_align, bits)``, data offset and length in bytes."""
    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(12)
        if len(head) < 12 or head[:4] not in (b"RIFF", b"RIFX") or head[8:12] != b"WAVE":
            raise InputError(f"{path}: not a RIFF/WAVE file")
        if head[:4] == b"RIFX":
            raise InputError(f"{path}: big-endian RIFX WAV is not supported; convert to RIFF")
        fmt = None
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
                if fmt is None:
                    raise InputError(f"{path}: 'data' chunk before any 'fmt ' chunk")
                return fmt, pos + 8, clen
            pos += 8 + clen + (clen & 1)
    if fmt is None:
        raise InputError(f"{path}: no 'fmt ' chunk; not a valid WAV file")
    raise InputError(f"{path}: no 'data' chunk; the file is truncated or not a WAV file")


def _open_wav(path: Path) -> TraceReader:
    (tag, nch, rate, align, bits), data_off, data_len = _wav_header(path)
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
    available = path.stat().st_size - data_off
    if data_len > available:
        raise InputError(f"{path}: truncated: the data chunk announces {data_len} bytes, "
                         f"the file holds {available}")
    n = data_len // align
    if n == 0:
        raise InputError(f"{path}: the data chunk holds no samples")
    # a plain array viewing the mapped file (arithmetic on numpy.memmap results is an
    # order of magnitude slower; the map stays open through the view's base)
    mm = np.asarray(np.memmap(path, dtype=np.uint8, mode="r", offset=data_off,
                              shape=(n, nch, width)))

    def channel(ch: int, start: int, stop: int) -> np.ndarray:
        raw = mm[start:stop, ch]
        if kind == "float":
            return np.ascontiguousarray(raw).view("<f4" if bits == 32 else "<f8")[:, 0] \
                .astype(np.float64)
        # (one float array, converted in place: the same values as the expressions
        # ``(v - 128) / 128`` and ``v / 2**(bits - 1)``)
        if bits == 8:
            out = raw[:, 0].astype(np.float64)
            out -= 128.0
            out *= 1.0 / 128.0
            return out
        if bits == 24:
            v = (raw[:, 0].astype(np.int32) | (raw[:, 1].astype(np.int32) << 8)
                 | (raw[:, 2].astype(np.int32) << 16))
            v = np.where(v >= 1 << 23, v - (1 << 24), v)
            out = v.astype(np.float64)
            out *= 1.0 / float(1 << 23)
            return out
        v = np.ascontiguousarray(raw).view("<i2" if bits == 16 else "<i4")[:, 0]
        out = v.astype(np.float64)
        out *= 1.0 / float(1 << (bits - 1))
        return out

    return TraceReader(path=path, sample_rate_hz=float(rate), n_samples=int(n), n_channels=nch,
                       unit="FS" if kind == "int" else "1", format="wav",
                       full_scale=1.0 if kind == "int" else None, bits=bits, _channel=channel)


def write_wav(path: str | Path, samples: np.ndarray, sample_rate_hz: float, *, bits: int = 16
              ) -> Path:
    """Write ``samples``, shape (n,) or (n, channels), in full-scale units, as PCM WAV.

    Values are rounded to ``bits`` (8, 16, 24 or 32) and saturate at full scale.
    Written atomically (a temporary file renamed into place).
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
    rate = int(round(sample_rate_hz))
    hdr = struct.pack("<4sI4s4sIHHIIHH4sI", b"RIFF", 36 + len(data), b"WAVE", b"fmt ", 16,
                      _WAVE_FORMAT_PCM, nch, rate, rate * nch * width, nch * width, bits,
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
_TIME_UNITS = {"s": 1.0, "sec": 1.0, "secs": 1.0, "second": 1.0, "seconds": 1.0, "ms": 1e-3,
               "us": 1e-6, "µs": 1e-6, "μs": 1e-6, "ns": 1e-9}
_VOLT_UNITS = {"v": 1.0, "volt": 1.0, "volts": 1.0, "mv": 1e-3, "uv": 1e-6, "µv": 1e-6,
               "μv": 1e-6, "kv": 1e3}
_TIME_NAMES = {"time", "t", "x-axis", "x axis", "second", "seconds", "sec", "s", "timestamp",
               "time stamp", "x", "temps", "zeit", "tiempo", "tempo"}
_INDEX_NAMES = {"index", "sample", "samples", "no", "no.", "n", "sequence", "point", "#"}
# a column name: base word(s), then optionally a unit in () or [], or after _ / or a blank
_NAME = re.compile(r"^(?P<base>[^()\[\]/_]*?)\s*(?:[(\[]\s*(?P<u1>[^)\]]*?)\s*[)\]]"
                   r"|[_/ ]\s*(?P<u2>[a-zµμ]+))?\s*$")
_RATE_KEYS = re.compile(r"^(sample[ _]?rate|sampling[ _]?rate|samplerate|fs)\b")
_INTERVAL_KEYS = re.compile(r"^(sample[ _]?interval|sampling[ _]?interval|xincrement|"
                            r"x[ _]?increment|time[ _]?per[ _]?point|dt)\b")
_HEAD_LINES = 200


def _split(line: str, delim: str | None) -> list[str]:
    parts = line.strip().split(delim) if delim else line.split()
    return [p.strip().strip('"').strip("'").strip() for p in parts]


def _is_num(s: str) -> bool:
    return bool(_NUM.match(s))


def _name_unit(name: str) -> tuple[str, str | None]:
    """``'t (s)'`` -> ``('t', 's')``; ``'time_s'`` -> ``('time', 's')``; ``'V'`` ->
    ``('v', None)``: a column name's base word and its unit, lower case."""
    s = name.strip().lower()
    m = _NAME.match(s)
    if not m:
        return s, None
    base, unit = m.group("base").strip(), m.group("u1") or m.group("u2")
    if unit is not None and unit not in _TIME_UNITS and unit not in _VOLT_UNITS:
        return s, None  # ('ch_1', 'x axis'): the suffix is no unit
    if not base and unit is not None:
        return unit, None  # '(s)' alone: a units cell
    return base, unit


def _header_rate(header_rows: list[list[str]]) -> float | None:
    """The sample rate stated on a ``key,value`` header line (Hz), or None."""
    for row in header_rows:
        if len(row) < 2 or not _is_num(row[1]):
            continue
        key, v = row[0].strip().lower(), float(row[1])
        unit = row[2].strip().lower() if len(row) > 2 else ""
        if _RATE_KEYS.match(key) and v > 0:
            return v * {"khz": 1e3, "mhz": 1e6, "ksa/s": 1e3, "msa/s": 1e6}.get(unit, 1.0)
        if _INTERVAL_KEYS.match(key) and v > 0:
            return 1.0 / (v * _TIME_UNITS.get(unit, 1.0))
    return None


def _open_csv(path: Path, sample_rate_hz: float | None) -> TraceReader:
    with open(path, "r", errors="replace") as fh:
        head = [fh.readline() for _ in range(_HEAD_LINES)]
    head = [h for h in head if h != ""]
    if not head:
        raise InputError(f"{path}: empty file")
    decimal = "."
    tail = [h for h in head[-20:] if h.strip()]
    delim: str | None = ","
    semi = tail and all(";" in h for h in tail)  # (';' splits first: ',' may be decimal)
    for d in ((";", ",", "\t", None) if semi else (",", ";", "\t", None)):
        if tail and sum(sum(_is_num(p) for p in _split(h, d)) >= 2 for h in tail) >= 0.8 * len(tail):
            delim = d
            break
        if d != "," and tail and sum(sum(_is_num(p.replace(",", ".")) for p in _split(h, d)) >= 2
                                     for h in tail) >= 0.8 * len(tail):
            delim = d  # decimal commas (a European locale's export)
            head = [h.replace(",", ".") for h in head]
            tail = [h.replace(",", ".") for h in tail]
            decimal = ","
            break
    else:
        if not (tail and sum(_is_num(h.strip().strip(",;")) for h in tail) >= 0.8 * len(tail)):
            raise InputError(f"{path}: cannot find a numeric block (expected columns separated "
                             "by ',', ';', tab or blanks, or one column of samples)")

    def numeric_cols(line):
        parts = _split(line, delim)
        return [i for i, p in enumerate(parts) if p and _is_num(p)], parts

    first = None  # the first line of the numeric block: its numeric columns repeat 5 times
    for i in range(len(head)):
        cols, _ = numeric_cols(head[i])
        if not cols:
            continue
        nxt = [numeric_cols(h)[0] for h in head[i + 1: i + 6] if h.strip()]
        if (nxt and all(c == cols for c in nxt)) or (not nxt and i == len(head) - 1):
            first = i
            break
    if first is None:
        raise InputError(f"{path}: no block of numeric rows found in the first {_HEAD_LINES} lines")
    header = [_split(h, delim) for h in head[:first] if h.strip()]
    cols, parts = numeric_cols(head[first])
    lower = [[p.lower() for p in row] for row in header]

    layout, time_col, data_cols = "generic", None, list(cols)
    t_scale, v_scale, t0_s, rate = 1.0, 1.0, None, None
    if len(parts) >= 5 and cols[:2] == [3, 4] and (
            parts[0] == "" or any(row and row[0].startswith("record length") for row in lower)):
        layout, time_col, data_cols = "tektronix-tds", 3, [c for c in cols if c >= 4]
        for i, h in enumerate(head):  # (its metadata rows carry samples in columns 4-5)
            hp = _split(h, delim)
            if len(hp) > 4 and _is_num(hp[3]) and _is_num(hp[4]):
                first = i
                break
    elif any(len(r) >= 4 and r[0] == "x" and "increment" in r for r in lower):
        layout = "rigol"
        names = next(r for r in lower if len(r) >= 4 and r[0] == "x" and "increment" in r)
        vals = header[lower.index(names) + 1] if lower.index(names) + 1 < len(header) else parts
        try:
            t0_s = float(vals[names.index("start")]) if "start" in names else 0.0
            incr = float(vals[names.index("increment")])
        except (ValueError, IndexError):
            raise InputError(f"{path}: Rigol header without numeric Start/Increment") from None
        if not incr > 0:
            raise InputError(f"{path}: Rigol Increment must be > 0, got {incr}")
        rate = 1.0 / incr
        data_cols = [c for c in cols if 1 <= c < len(names) and names[c].startswith("ch")] \
            or [c for c in cols if c >= 1][:1]
    else:
        # the names row: the last header row with a name over the first numeric column
        names = None
        for row in reversed(header):
            if len(row) > cols[0] and any(re.search(r"[A-Za-z]", q) for q in row):
                names = row
                break
        units_row = None
        if names is not None:
            idx = len(header) - 1 - header[::-1].index(names)
            nxt = lower[idx + 1] if idx + 1 < len(lower) else None
            if nxt and all(q.strip("()[] ") in _TIME_UNITS or q.strip("()[] ") in _VOLT_UNITS
                           for q in nxt if q):
                units_row = [q.strip("()[] ") for q in nxt]
                if names[0].lower() == "x-axis":
                    layout = "keysight"
                elif any("(" in q for q in nxt):
                    layout = "picoscope"
            elif all(_name_unit(q)[0] in _TIME_UNITS or _name_unit(q)[0] in _VOLT_UNITS
                     for q in names if q):
                # the names row itself is a units row, e.g. '(ms),(mV)' or 's,V'
                units_row = [_name_unit(q)[0] for q in names]
                names = None
        parsed = [_name_unit(q) for q in names] if names is not None else []
        unit_of = lambda c: (units_row[c] if units_row is not None and c < len(units_row)
                             and units_row[c] else parsed[c][1] if c < len(parsed) else None)
        base0 = parsed[cols[0]][0] if cols[0] < len(parsed) else ""
        if base0 in _TIME_NAMES or unit_of(cols[0]) in _TIME_UNITS:
            time_col, data_cols = cols[0], cols[1:]
        elif base0 in _INDEX_NAMES:
            data_cols = cols[1:]
        elif names is None and units_row is None and len(cols) >= 2:
            # no names: two or more columns, the first increasing -> a time column
            time_col, data_cols = cols[0], cols[1:]
        if any(r and r[0].startswith("lecroy") for r in lower):
            layout = "lecroy"
        if time_col is not None:
            u = unit_of(time_col)
            t_scale = _TIME_UNITS.get(u, 1.0) if u else 1.0
        if data_cols:
            u = unit_of(data_cols[0])
            v_scale = _VOLT_UNITS.get(u, 1.0) if u else 1.0
    if not data_cols:
        raise InputError(f"{path}: found no voltage column in the numeric block")
    stated = rate if rate is not None else _header_rate(header)

    usecols = ([time_col] if time_col is not None else []) + data_cols
    arr = _read_block(path, first, delim, usecols, decimal)
    n_rows = arr.shape[0]
    if time_col is not None:
        t = arr[:, 0] * t_scale
        if n_rows < 2 or not np.all(np.diff(t) > 0):
            bad = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1 if n_rows >= 2 else 0
            raise InputError(f"{path}: line {first + bad + 1}: the time column is not increasing")
        dt = (t[-1] - t[0]) / (n_rows - 1)
        dev = np.abs(t - (t[0] + dt * np.arange(n_rows)))
        if dev.max() > 0.5 * dt:
            i = int(np.argmax(dev))
            raise InputError(f"{path}: line {first + i + 1}: irregular sampling in the time "
                             f"column ({dev.max() / dt:.2f} steps off a uniform grid of "
                             f"{dt:.6g} s)")
        rate, t0_s = 1.0 / dt, float(t[0])
        if stated is not None and abs(rate / stated - 1) > 1e-3:
            raise InputError(f"{path}: the time column gives {rate:g} Hz but the header says "
                             f"{stated:g} Hz")
        samples = arr[:, 1:] * v_scale
    else:
        rate = stated if stated is not None else sample_rate_hz
        if rate is None:
            raise InputError(f"{path}: no time column and no sample-rate header line; set "
                             "[microphone] sample_rate_hz in experiment.toml")
        t0_s = t0_s or 0.0
        samples = arr * v_scale
    samples = np.ascontiguousarray(samples.T)  # (channels, n): one contiguous row each

    def channel(ch: int, start: int, stop: int) -> np.ndarray:
        return samples[ch, start:stop].copy()

    return TraceReader(path=path, sample_rate_hz=float(rate), n_samples=int(n_rows),
                       n_channels=samples.shape[0], unit="V", t0_s=float(t0_s),
                       format=f"csv/{layout}", full_scale=None, _channel=channel)


def _read_block(path: Path, skip: int, delim: str | None, usecols: list[int],
                decimal: str = ".") -> np.ndarray:
    """The numeric rows from line ``skip`` on, columns ``usecols``, float64 (rows, cols).

    Trailing blank lines are ignored; any other non-numeric or missing value is an
    error naming its line."""
    import pandas as pd
    sep = delim if delim else r"\s+"
    try:  # the fast path: every value numeric
        arr = pd.read_csv(path, sep=sep, header=None, skiprows=skip, usecols=usecols,
                          engine="c", skip_blank_lines=True, dtype=np.float64,
                          decimal=decimal)[usecols] \
            .to_numpy(dtype=np.float64)
        if np.all(np.isfinite(arr)):
            return arr
    except (ValueError, pd.errors.ParserError):
        pass
    except pd.errors.EmptyDataError:
        raise InputError(f"{path}: no numeric rows") from None
    try:  # find the damaged line
        df = pd.read_csv(path, sep=sep, header=None, skiprows=skip, usecols=usecols,
                         engine="c", skip_blank_lines=False, dtype=str, keep_default_na=False,
                         na_filter=False)[usecols]
    except (ValueError, pd.errors.ParserError) as exc:
        raise InputError(f"{path}: unreadable numeric rows ({exc})") from None
    if decimal != ".":
        df = df.apply(lambda c: c.str.replace(decimal, ".", regex=False))
    blank = (df == "").all(axis=1).to_numpy()
    last = len(blank) - (int(np.argmin(blank[::-1])) if not blank.all() else len(blank))
    arr = df.iloc[:last].apply(pd.to_numeric, errors="coerce").to_numpy(
        dtype=np.float64, na_value=np.nan)
    bad = ~np.all(np.isfinite(arr), axis=1)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise InputError(f"{path}: line {skip + row + 1}: missing or non-numeric value "
                         "(truncated or damaged export?)")
    return arr
