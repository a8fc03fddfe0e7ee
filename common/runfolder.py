"""The recorded-run folder: ``experiment.toml`` beside the recordings.

A run folder holds ``experiment.toml`` and the recordings it has::

    RUN_DIR/
        experiment.toml
        video.avi | video.mp4 | frames/*.png     (optional: the CCD recording)
        mic.wav | mic.csv                        (optional: the microphone trace)

``experiment.toml``::

    [column]
    beads = 10
    bead_diameter_mm = 2.99
    material = "steel"            # free text
    [drive]
    frequency_hz = 21.0
    amplitude_mm = 1.97
    [camera]                      # optional section
    fps = 50.0                    # optional: overrides the container's rate
    mm_per_px = 0.05              # optional: otherwise calibrated
    exposure_ms = 1.0             # optional
    fiducial_offset_mm = 5.0      # optional: a bright mark on the cell this far below the plate surface
    [microphone]                  # optional section
    sample_rate_hz = 50000        # needed for CSV only
    channel = 0                   # optional
    drive_channel = 1             # optional: a channel carrying the drive signal
    band_low_hz = 20.0            # optional: the microphone's band-pass corners (data sheet;
    band_high_hz = 20000.0        #   default 20 Hz-20 kHz), for the absolute impact timing
    [site]                        # optional section
    gravity_m_s2 = 9.8066         # optional: the lab's free fall (the video's scale from gravity)

Unknown keys and missing required keys are errors naming the key.  The reader
never writes into the folder: recordings are read-only to beadcol.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, asdict
from pathlib import Path

from beadcol.common.constants import G_M_S2
from beadcol.common.errors import InputError


# section -> key -> (type, required)
_SCHEMA: dict[str, dict[str, tuple[type | tuple, bool]]] = {
    "column": {"beads": (int, True), "bead_diameter_mm": ((int, float), True),
               "material": (str, False)},
    "drive": {"frequency_hz": ((int, float), True), "amplitude_mm": ((int, float), True)},
    "camera": {"fps": ((int, float), False), "mm_per_px": ((int, float), False),
               "exposure_ms": ((int, float), False), "fiducial_offset_mm": ((int, float), False)},
    "microphone": {"sample_rate_hz": ((int, float), False), "channel": (int, False),
                   "drive_channel": (int, False), "band_low_hz": ((int, float), False),
                   "band_high_hz": ((int, float), False)},
    "site": {"gravity_m_s2": ((int, float), False)},
}
_REQUIRED_SECTIONS = ("column", "drive")
_POSITIVE = {"beads", "bead_diameter_mm", "frequency_hz", "fps", "mm_per_px", "exposure_ms",
             "sample_rate_hz", "gravity_m_s2", "band_low_hz", "band_high_hz"}
# keys stored under another attribute name (section, key) -> attribute
_ATTRIBUTE = {("microphone", "band_low_hz"): "mic_band_low_hz",
              ("microphone", "band_high_hz"): "mic_band_high_hz"}
_NONNEGATIVE = {"amplitude_mm", "fiducial_offset_mm", "channel", "drive_channel"}

VIDEO_NAMES = ("video.avi", "video.mp4")
MIC_NAMES = ("mic.wav", "mic.csv")


@dataclass(frozen=True)
class Experiment:
    """The parsed ``experiment.toml`` of one run folder, plus where its recordings are.

    Attributes carry units in their names; optional values are ``None`` when absent.
    """

    folder: Path
    beads: int
    bead_diameter_mm: float
    frequency_hz: float
    amplitude_mm: float
    material: str | None = None
    fps: float | None = None
    mm_per_px: float | None = None
    exposure_ms: float | None = None
    fiducial_offset_mm: float | None = None
    sample_rate_hz: float | None = None
    channel: int | None = None
    drive_channel: int | None = None
    mic_band_low_hz: float | None = None
    mic_band_high_hz: float | None = None
    gravity_m_s2: float | None = None
    video_path: Path | None = None
    frames_dir: Path | None = None
    mic_path: Path | None = None
    extra: dict = field(default_factory=dict, repr=False)

    @property
    def omega_rad_s(self) -> float:
        """Angular drive frequency 2 pi f (rad/s)."""
        return 2.0 * math.pi * self.frequency_hz

    @property
    def gamma(self) -> float:
        """Normalised plate acceleration Gamma = A omega^2 / g (dimensionless)."""
        return self.amplitude_mm * 1e-3 * self.omega_rad_s ** 2 / G_M_S2

    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop("extra")
        d["gamma"] = self.gamma
        return {k: (str(v) if isinstance(v, Path) else v) for k, v in d.items()}


def read_experiment(folder: str | Path) -> Experiment:
    """Read and validate ``folder/experiment.toml``.

    Parameters
    ----------
    folder : path
        The run folder.

    Returns
    -------
    Experiment

    Raises
    ------
    InputError
        Folder or file missing, TOML unreadable, an unknown or missing key, a value
        of the wrong type or out of range -- the message names the file and key.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: not a run folder (no such directory)")
    path = folder / "experiment.toml"
    if not path.is_file():
        raise InputError(f"{path}: missing; a run folder must hold experiment.toml")
    try:
        raw = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid TOML ({exc})") from None

    values: dict[str, object] = {}
    for section in raw:
        if section not in _SCHEMA:
            raise InputError(f"{path}: unknown section [{section}]; expected one of "
                             f"{', '.join('[' + s + ']' for s in _SCHEMA)}")
        if not isinstance(raw[section], dict):
            raise InputError(f"{path}: '{section}' must be a [section], got a value")
    for section in _REQUIRED_SECTIONS:
        if section not in raw:
            raise InputError(f"{path}: missing required section [{section}]")
    for section, keys in _SCHEMA.items():
        got = raw.get(section, {})
        for key in got:
            if key not in keys:
                raise InputError(f"{path}: unknown key '{section}.{key}'; expected one of "
                                 f"{', '.join(keys)}")
        for key, (typ, required) in keys.items():
            if key not in got:
                if required:
                    raise InputError(f"{path}: missing required key '{section}.{key}'")
                continue
            v = got[key]
            if isinstance(v, bool) or not isinstance(v, typ):
                want = typ.__name__ if isinstance(typ, type) else "a number"
                raise InputError(f"{path}: '{section}.{key}' must be {want}, got {v!r}")
            if isinstance(v, float) and not math.isfinite(v):
                raise InputError(f"{path}: '{section}.{key}' must be finite, got {v!r}")
            if key in _POSITIVE and not v > 0:
                raise InputError(f"{path}: '{section}.{key}' must be > 0, got {v!r}")
            if key in _NONNEGATIVE and v < 0:
                raise InputError(f"{path}: '{section}.{key}' must be >= 0, got {v!r}")
            values[_ATTRIBUTE.get((section, key), key)] = float(v) if typ == (int, float) else v
    lo, hi = values.get("mic_band_low_hz"), values.get("mic_band_high_hz")
    if not (lo if lo is not None else 20.0) < (hi if hi is not None else 20_000.0):
        raise InputError(f"{path}: 'microphone.band_low_hz' must be below 'microphone.band_high_hz' "
                         f"(defaults 20 and 20000 Hz), got {lo!r} and {hi!r}")

    video = next((folder / n for n in VIDEO_NAMES if (folder / n).is_file()), None)
    frames = folder / "frames"
    frames = frames if frames.is_dir() else None
    mic = next((folder / n for n in MIC_NAMES if (folder / n).is_file()), None)
    return Experiment(folder=folder, video_path=video, frames_dir=frames, mic_path=mic,
                      **values)


def write_experiment(folder: str | Path, *, beads: int, bead_diameter_mm: float,
                     frequency_hz: float, amplitude_mm: float, material: str | None = None,
                     camera: dict | None = None, microphone: dict | None = None,
                     site: dict | None = None) -> Path:
    """Write an ``experiment.toml`` (used by the forward models and the demo set)."""
    from beadcol.common.tables import atomic_path

    def fmt(v):
        if isinstance(v, str):
            return '"' + v.replace('"', '\\"') + '"'
        if isinstance(v, bool):
            return "true" if v else "false"
        return repr(v)

    lines = ["[column]", f"beads = {int(beads)}", f"bead_diameter_mm = {fmt(float(bead_diameter_mm))}"]
    if material is not None:
        lines.append(f"material = {fmt(material)}")
    lines += ["", "[drive]", f"frequency_hz = {fmt(float(frequency_hz))}",
              f"amplitude_mm = {fmt(float(amplitude_mm))}"]
    for name, sec in (("camera", camera), ("microphone", microphone), ("site", site)):
        if sec:
            lines += ["", f"[{name}]"] + [f"{k} = {fmt(v)}" for k, v in sec.items()]
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    target = folder / "experiment.toml"
    with atomic_path(target) as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    read_experiment(folder)  # what we write must read back
    return target
