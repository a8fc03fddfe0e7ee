"""Frame-by-frame reading."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from common.errors import InputError
from vision import open_video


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
