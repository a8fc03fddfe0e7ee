"""Frame-by-frame reading."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from beadcol.common.errors import InputError
from beadcol.vision import open_video


def test_png_sequence_in_name_order(tmp_path):
    for k in (2, 0, 1):
        cv2.imwrite(str(tmp_path / f"{k:03d}.png"), np.full((8, 6), 10 * k, np.uint8))
    src = open_video(tmp_path)
    assert src.frame_count == 3 and src.shape == (8, 6) and src.fps is None
    assert [int(f[0, 0]) for f in src] == [0, 10, 20]


def test_png_of_another_size_names_the_frame(tmp_path):
    cv2.imwrite(str(tmp_path / "000.png"), np.zeros((8, 6), np.uint8))
    cv2.imwrite(str(tmp_path / "001.png"), np.zeros((9, 6), np.uint8))
    with pytest.raises(InputError, match="001.png: frame 1 is 6x9 px"):
        list(open_video(tmp_path))


def test_unreadable_files(tmp_path):
    (tmp_path / "video.avi").write_bytes(b"not a video at all" * 10)
    with pytest.raises(InputError, match="video.avi"):
        open_video(tmp_path / "video.avi")
    with pytest.raises(InputError, match="no such video file"):
        open_video(tmp_path / "missing.avi")
    (tmp_path / "f").mkdir()
    with pytest.raises(InputError, match="no \\*.png frames"):
        open_video(tmp_path / "f")


def test_mjpg_frames_decoded_straight_to_grey(tmp_path):
    """MJPG packets are decoded to grey directly; the frames equal the colour decode's grey
    within 1 ADU, and a truncated file names the frame."""
    from tests.vision._helpers import SMALL, make_run, replace
    make_run(tmp_path, np.random.default_rng(2), camera=replace(SMALL, format="mjpg"), n_frames=12)
    src = open_video(tmp_path / "video.avi")
    assert src.raw_jpeg
    fast = list(src)
    cap = cv2.VideoCapture(str(tmp_path / "video.avi"))
    ref = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        ref.append(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    assert len(fast) == len(ref) == 12
    for a, b in zip(fast, ref):
        assert a.shape == b.shape and a.dtype == np.uint8
        assert np.abs(a.astype(int) - b).max() <= 1
    v = tmp_path / "video.avi"
    v.write_bytes(v.read_bytes()[: v.stat().st_size * 2 // 3])
    with pytest.raises(InputError, match=r"video.avi: frame \d+ cannot be decoded"):
        list(open_video(v))


def test_prefetch_keeps_order_raises_and_stops():
    import threading
    from beadcol.vision.video import prefetch

    def frames(n, fail_at=None):
        for k in range(n):
            if k == fail_at:
                raise InputError(f"frame {k} cannot be decoded")
            yield np.full((2, 2), k, np.uint8)

    assert [int(f[0, 0]) for f in prefetch(frames(50), depth=4)] == list(range(50))
    with pytest.raises(InputError, match="frame 7"):
        list(prefetch(frames(50, fail_at=7), depth=4))
    it = prefetch(frames(10 ** 6), depth=4)
    assert int(next(it)[0, 0]) == 0
    it.close()  # the reader thread must stop instead of decoding the rest
    for th in threading.enumerate():
        if th.name == "vision-prefetch":
            th.join(2.0)
            assert not th.is_alive()


def test_decode_ahead_equals_the_reader_raises_and_stops(tmp_path):
    """The pipeline's threaded MJPG decoding (setup frames on two threads, then one) yields
    exactly the reader's frames in order, raises the same errors, and stops its threads."""
    import threading
    from tests.vision._helpers import SMALL, make_run, replace
    from beadcol.vision.video import decode_ahead
    make_run(tmp_path, np.random.default_rng(3), camera=replace(SMALL, format="mjpg"), n_frames=12)
    src = open_video(tmp_path / "video.avi")
    assert src.raw_jpeg
    ref = list(src)
    for boost, workers, depth in ((0, None, 16), (5, 2, 16), (5, 2, 2), (100, 2, 3)):
        got = list(decode_ahead(src, depth=depth, workers=workers, boost=boost))
        assert len(got) == len(ref)
        assert all(np.array_equal(a, b) for a, b in zip(got, ref))
    it = decode_ahead(src, depth=2, workers=2, boost=4)
    assert np.array_equal(next(it), ref[0])
    it.close()
    for th in threading.enumerate():
        if th.name == "vision-prefetch" or th.name.startswith("vision-decode"):
            th.join(2.0)
            assert not th.is_alive()
    v = tmp_path / "video.avi"
    v.write_bytes(v.read_bytes()[: v.stat().st_size * 2 // 3])
    src = open_video(v)
    with pytest.raises(InputError) as ref_exc:
        list(src)
    with pytest.raises(InputError) as exc:
        list(decode_ahead(src, depth=4, workers=2, boost=6))
    assert str(exc.value) == str(ref_exc.value)


def test_median_is_numpys():
    """The partition median of the setup's robust statistics equals np.median exactly."""
    from beadcol.vision.detect import _image_stats, _median, _robust_std
    rng = np.random.default_rng(4)
    for n in (1, 2, 3, 4, 11, 1000, 1001, 5462):
        for dtype in (np.float64, np.float32):
            x = np.round(rng.normal(size=n) * 7).astype(dtype) if n % 2 else \
                (rng.normal(size=n) * 1e3).astype(dtype)
            assert _median(x) == float(np.median(x))
            med = float(np.median(x.astype(float)))
            assert _robust_std(x) == 1.4826 * float(np.median(np.abs(x.astype(float) - med)))
    img = rng.gamma(2.0, 3.0, size=(40, 50)).astype(np.float32)
    sub = img[::3, ::3].ravel()
    med = float(np.median(sub))
    assert _image_stats(img) == (med, 1.4826 * float(np.median(np.abs(sub - med))))
    assert np.isnan(_median(np.array([1.0, np.nan, 2.0])))
