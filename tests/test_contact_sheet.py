"""The contact sheet: evenly spaced frames of a video, first and last included, tiled in order."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from fhtp.runtime.contact_sheet import contact_sheet, read_frames
from fhtp.runtime.errors import FhtpError


def write_video(path, n: int) -> None:
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for i in range(n):
        out.write(np.full((48, 64, 3), 10 * i, np.uint8))  # frame i has grey level 10 i
    out.release()


def test_picks_are_evenly_spaced_from_first_to_last_frame(tmp_path):
    video = tmp_path / "v.avi"
    write_video(video, 10)
    frames = read_frames(video, 4)
    assert [i for i, _ in frames] == [0, 3, 6, 9]
    assert [int(round(f.mean() / 10)) for _, f in frames] == [0, 3, 6, 9]


def test_tiles_fill_rows_of_the_given_columns(tmp_path):
    video = tmp_path / "v.avi"
    write_video(video, 5)
    sheet = contact_sheet(read_frames(video, 5), columns=2, tile_width=128)
    assert sheet.shape == (3 * 96, 2 * 128, 3)
    assert sheet[-96:, 128:].min() == 255  # the sixth tile is empty (white)


def test_an_unreadable_file_is_one_line_error(tmp_path):
    bad = tmp_path / "bad.mp4"
    bad.write_text("not a video")
    with pytest.raises(FhtpError, match="bad.mp4"):
        read_frames(bad, 3)
