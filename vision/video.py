"""Frame-by-frame reading of videos and image sequences (the only OpenCV reader).

:func:`open_video` returns a :class:`VideoSource`: an iterable of 8-bit grey
frames that holds one frame at a time, whatever the video's length.  Errors are
:class:`common.errors.InputError` naming the file and the frame.
"""
from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Iterator

import numpy as np

from common.errors import InputError

logger = logging.getLogger(__name__)

VIDEO_SUFFIXES = (".avi", ".mp4", ".mkv", ".mov")


class VideoSource:
    """A video file or a folder of ``*.png`` frames, read one frame at a time.

    Attributes
    ----------
    path : Path
        The file or the frames folder.
    fps : float or None
        The container's frame rate (None for an image sequence or when the
        container does not say).
    frame_count : int or None
        The container's frame count (exact for image sequences; an estimate,
        possibly None, for some containers).
    shape : tuple (height_px, width_px)
        Frame size, from the first frame.
    """

    def __init__(self, path: str | Path):
        import cv2
        self.path = Path(path)
        self._files: list[Path] | None = None
        self.raw_jpeg = False
        if self.path.is_dir():
            self._files = sorted(self.path.glob("*.png"))
            if not self._files:
                raise InputError(f"{self.path}: no *.png frames in the folder")
            self.fps = None
            self.frame_count = len(self._files)
            first = self._read_png(0)
        else:
            if not self.path.is_file():
                raise InputError(f"{self.path}: no such video file")
            cap = cv2.VideoCapture(str(self.path))
            if not cap.isOpened():
                raise InputError(f"{self.path}: OpenCV cannot open the video (corrupt, or an "
                                 f"unsupported codec)")
            fps = cap.get(cv2.CAP_PROP_FPS)
            n = cap.get(cv2.CAP_PROP_FRAME_COUNT)
            fourcc = int(cap.get(cv2.CAP_PROP_FOURCC))
            ok, img = cap.read()
            cap.release()
            if not ok or img is None:
                raise InputError(f"{self.path}: frame 0 cannot be decoded (corrupt or empty video)")
            self.fps = float(fps) if fps and math.isfinite(fps) and fps > 0 else None
            self.frame_count = int(n) if n and math.isfinite(n) and n > 0 else None
            first = _to_grey(img)
            self.raw_jpeg = fourcc_text(fourcc) == "MJPG" and self._raw_jpeg_works(first.shape)
        self.shape = first.shape

    raw_jpeg: bool = False
    """True when frames are decoded straight to grey from the container's JPEG packets (an
    MJPG video): the luma plane is all the pipeline uses, so colour reconstruction and the
    conversion back to grey are skipped (about 1.5x faster than ``cv2.VideoCapture.read``)."""

    def _raw_jpeg_works(self, shape) -> bool:
        import cv2
        cap = cv2.VideoCapture(str(self.path))
        try:
            if not cap.set(cv2.CAP_PROP_FORMAT, -1):
                return False
            ok, pkt = cap.read()
            if not ok or pkt is None or pkt.ndim > 2 or pkt.dtype != np.uint8:
                return False
            img = cv2.imdecode(pkt.reshape(-1), cv2.IMREAD_GRAYSCALE)
            return img is not None and img.shape == tuple(shape)
        except cv2.error:
            return False
        finally:
            cap.release()

    def __repr__(self) -> str:
        return (f"VideoSource({str(self.path)!r}, frames={self.frame_count}, fps={self.fps}, "
                f"shape={self.shape})")

    def _read_png(self, k: int) -> np.ndarray:
        import cv2
        f = self._files[k]
        img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise InputError(f"{f}: frame {k} cannot be decoded (corrupt or not a PNG)")
        img = _to_grey(img)
        if k and img.shape != self.shape:
            raise InputError(f"{f}: frame {k} is {img.shape[1]}x{img.shape[0]} px, the first "
                             f"frame {self.shape[1]}x{self.shape[0]} px")
        return img

    def __iter__(self) -> Iterator[np.ndarray]:
        """Yield frames as uint8 arrays of shape ``shape``, in order.

        Raises InputError naming the file and frame when a frame cannot be
        decoded, changes size, or the file ends before the frame count it
        declares (truncation).
        """
        if self._files is not None:
            for k in range(len(self._files)):
                yield self._read_png(k)
            return
        import cv2
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise InputError(f"{self.path}: OpenCV cannot open the video")
        raw = self.raw_jpeg and cap.set(cv2.CAP_PROP_FORMAT, -1)
        k = 0
        try:
            while True:
                ok, img = cap.read()
                if not ok or img is None:
                    break
                if raw:
                    g = cv2.imdecode(img.reshape(-1), cv2.IMREAD_GRAYSCALE)
                    if g is None:
                        raise InputError(f"{self.path}: frame {k} cannot be decoded (corrupt JPEG "
                                         f"data)")
                else:
                    g = _to_grey(img)
                if g.shape != self.shape:
                    raise InputError(f"{self.path}: frame {k} is {g.shape[1]}x{g.shape[0]} px, "
                                     f"the first frame {self.shape[1]}x{self.shape[0]} px")
                yield g
                k += 1
        finally:
            cap.release()
        if k == 0:
            raise InputError(f"{self.path}: frame 0 cannot be decoded")
        if self.frame_count is not None and k < self.frame_count:
            raise InputError(f"{self.path}: frame {k} cannot be decoded: the file declares "
                             f"{self.frame_count} frames (truncated or corrupt video)")


def fourcc_text(code: int) -> str:
    """The four characters of an OpenCV FOURCC code (``CAP_PROP_FOURCC``)."""
    return "".join(chr((int(code) >> (8 * i)) & 0xFF) for i in range(4))


def _to_grey(img: np.ndarray) -> np.ndarray:
    import cv2
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
        elif img.shape[2] == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        else:
            img = img[:, :, 0]
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise InputError(f"unsupported pixel type {img.dtype} (expected 8- or 16-bit)")
    return np.ascontiguousarray(img)


def prefetch(frames, depth: int = 16) -> Iterator[np.ndarray]:
    """Iterate over ``frames`` with the decoding done ahead in a background thread.

    OpenCV releases the GIL while it decodes and the per-frame kernels of
    :mod:`vision` release it while they run, so on two cores decoding and
    analysis overlap.  At most ``depth`` decoded frames wait in the queue
    (memory stays bounded).  An exception raised while reading (a corrupt or
    truncated file) is raised here, after the frames read before it.  Closing
    the generator (or leaving the loop) stops the thread.
    """
    import queue
    import threading
    q: queue.Queue = queue.Queue(maxsize=max(1, int(depth)))
    stop = threading.Event()
    done = object()

    def work():
        it = iter(frames)
        try:
            for f in it:
                while not stop.is_set():
                    try:
                        q.put((f, None), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    break
        except BaseException as exc:  # handed to the consumer
            q.put((done, exc))
            return
        finally:
            close = getattr(it, "close", None)
            if close is not None:
                close()
        q.put((done, None))

    th = threading.Thread(target=work, name="vision-prefetch", daemon=True)
    th.start()
    try:
        while True:
            f, exc = q.get()
            if f is done:
                if exc is not None:
                    raise exc
                return
            yield f
    finally:
        stop.set()
        while th.is_alive():  # unblock a producer waiting on a full queue
            try:
                q.get_nowait()
            except queue.Empty:
                th.join(0.05)


def open_video(path: str | Path) -> VideoSource:
    """Open a video file (``.avi``, ``.mp4``, ...) or a folder of ``*.png`` frames.

    Parameters
    ----------
    path : path
        A video file OpenCV can decode, or a folder whose ``*.png`` files, in
        name order, are the frames.

    Returns
    -------
    VideoSource

    Raises
    ------
    InputError
        The path is missing, unreadable, or its first frame cannot be decoded.
    """
    return VideoSource(path)


def decode_rate(path: str | Path, max_frames: int | None = None) -> tuple[int, float]:
    """Decode a video as fast as OpenCV can (no processing): ``(frames, seconds)``.

    The reference of the end-to-end speed target (bare decoding of the same
    file, including conversion to grey).
    """
    import time
    src = open_video(path)
    t = time.perf_counter()
    n = 0
    for _ in src:
        n += 1
        if max_frames is not None and n >= max_frames:
            break
    return n, time.perf_counter() - t
