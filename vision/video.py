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

from beadcol.common.errors import InputError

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
                _check_frame_shape(self.path, k, g, self.shape)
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


def _check_frame_shape(path, k: int, g: np.ndarray, shape: tuple) -> None:
    """Every frame must have the first frame's size: else an error naming file and frame."""
    if g.shape != shape:
        raise InputError(f"{path}: frame {k} is {g.shape[1]}x{g.shape[0]} px, "
                         f"the first frame {shape[1]}x{shape[0]} px")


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


def _stop_producer(stop, q, th) -> None:
    """Tell a producer thread to stop and wait for it, draining the queue it may block on."""
    import queue

    stop.set()
    while th.is_alive():  # unblock a producer waiting on a full queue
        try:
            q.get_nowait()
        except queue.Empty:
            th.join(0.05)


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
        _stop_producer(stop, q, th)


def decode_ahead(src: "VideoSource", depth: int = 16, workers: int | None = None,
                 boost: int = 0) -> Iterator[np.ndarray]:
    """Iterate over the frames of ``src`` decoded ahead by background threads.

    For an MJPG video read from its JPEG packets (``src.raw_jpeg``), one thread
    reads the packets (cheap) and decodes them in order. The first ``boost``
    frames (the pipeline's setup frames, which the consumer only waits for) are
    decoded by ``workers`` threads instead (default: 2 when there are two cores);
    the rest by the reading thread alone, which leaves a core to the analysis.
    Any other video: :func:`prefetch`.

    At most ``depth`` frames are read ahead of the consumer (memory stays
    bounded). A frame that does not decode, changes size, or a file that ends
    before the frame count it declares raises an :class:`InputError` naming the
    file and the frame, after the frames before it. Closing the generator stops
    the threads. The frames are exactly those of iterating ``src``.
    """
    import os
    if workers is None:
        workers = min(2, os.cpu_count() or 1)
    if not getattr(src, "raw_jpeg", False):
        return prefetch(src, depth=depth)
    return _jpeg_ahead(src, max(1, int(depth)), int(workers) if boost > 0 else 1, int(boost))


class _Done:
    """A decoded frame in place of a future (decoded by the reading thread itself)."""
    __slots__ = ("value",)

    def __init__(self, value):
        self.value = value

    def result(self):
        return self.value


def _jpeg_ahead(src: "VideoSource", depth: int, workers: int, boost: int
                ) -> Iterator[np.ndarray]:
    import queue
    import threading
    from concurrent.futures import ThreadPoolExecutor
    import cv2
    path = src.path
    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    done = object()
    pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="vision-decode") \
        if workers > 1 else None

    def put(item) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def work():
        cap = cv2.VideoCapture(str(path))
        n = 0
        last = None
        try:
            if not cap.isOpened() or not cap.set(cv2.CAP_PROP_FORMAT, -1):
                put((done, InputError(f"{path}: OpenCV cannot open the video")))
                return
            while not stop.is_set():
                ok, pkt = cap.read()
                if not ok or pkt is None:
                    break
                if pool is not None and n < boost:
                    fut = last = pool.submit(cv2.imdecode, pkt.reshape(-1), cv2.IMREAD_GRAYSCALE)
                else:
                    if last is not None:  # the boosted frames first: the consumer waits on them
                        last.exception()
                        last = None
                    try:
                        fut = _Done(cv2.imdecode(pkt.reshape(-1), cv2.IMREAD_GRAYSCALE))
                    except cv2.error:
                        fut = _Done(None)
                if not put((fut, None)):
                    return
                n += 1
            put((done, n))
        except BaseException as exc:  # handed to the consumer
            put((done, exc))
        finally:
            cap.release()

    th = threading.Thread(target=work, name="vision-prefetch", daemon=True)
    th.start()
    k = 0
    try:
        while True:
            item, info = q.get()
            if item is done:
                if isinstance(info, BaseException):
                    raise info
                if k == 0:
                    raise InputError(f"{path}: frame 0 cannot be decoded")
                if src.frame_count is not None and k < src.frame_count:
                    raise InputError(f"{path}: frame {k} cannot be decoded: the file declares "
                                     f"{src.frame_count} frames (truncated or corrupt video)")
                return
            try:
                g = item.result()
            except cv2.error:
                g = None
            if g is None:
                raise InputError(f"{path}: frame {k} cannot be decoded (corrupt JPEG data)")
            _check_frame_shape(path, k, g, src.shape)
            yield g
            k += 1
    finally:
        _stop_producer(stop, q, th)
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)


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
