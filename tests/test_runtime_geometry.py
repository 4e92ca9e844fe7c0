"""Crop, resize and intrinsics: portrait and non-16:9 sources are centre-cropped to the
model's aspect ratio, and the intrinsics follow every crop and resize."""
from __future__ import annotations

import json

import numpy as np
import pytest

from fhtp.runtime.geometry import (FrameGeometry, Intrinsics, IntrinsicsError, IntrinsicsSpec, load_intrinsics,
                                   parse_intrinsics)


@pytest.mark.parametrize("source, crop", [
    ((1920, 1080), (0, 0, 1920, 1080)),  # 16:9 already: no crop
    ((1080, 1920), (0, 656, 1080, 608)),  # portrait: top and bottom cut
    ((640, 480), (0, 60, 640, 360)),  # 4:3: top and bottom cut
    ((2000, 500), (555, 0, 889, 500)),  # very wide: sides cut
])
def test_plan_centre_crops_to_the_input_aspect_ratio(source, crop):
    g = FrameGeometry.plan(*source, 480, 270)
    assert g.crop == crop
    x0, y0, w, h = g.crop
    assert abs(w / h - 480 / 270) < 0.01
    assert x0 * 2 + w in (source[0], source[0] - 1) and y0 * 2 + h in (source[1], source[1] - 1)


@pytest.mark.parametrize("source", [(1920, 1080), (1080, 1920), (640, 480), (7680, 4320)])
def test_intrinsics_follow_crop_and_resize(source):
    """A 3D point projects to the same place whether projected with the source camera and
    then cropped+resized, or projected directly with the input-size intrinsics."""
    g = FrameGeometry.plan(*source, 480, 270)
    cam = Intrinsics(fx=0.9 * source[0], fy=0.85 * source[0], cx=source[0] / 2 + 7, cy=source[1] / 2 - 5,
                     width=source[0], height=source[1])
    points = np.array([[0.05, -0.03, 0.4], [-0.1, 0.08, 0.7], [0.0, 0.0, 1.0]])
    k_src, k_in = cam.matrix().astype(np.float64), g.intrinsics_to_input(cam).matrix().astype(np.float64)
    uv_src = (points @ k_src.T)[:, :2] / points[:, 2:]
    uv_in = (points @ k_in.T)[:, :2] / points[:, 2:]
    np.testing.assert_allclose(g.to_input(uv_src), uv_in, rtol=1e-5, atol=1e-3)
    np.testing.assert_allclose(g.to_source(uv_in), uv_src, rtol=1e-5, atol=1e-2)


def test_intrinsics_at_another_resolution_are_scaled_to_the_source():
    cam = Intrinsics(1000.0, 1000.0, 960.0, 540.0, 1920, 1080)
    half = cam.scaled_to(960, 540)
    assert (half.fx, half.fy, half.cx, half.cy) == (500.0, 500.0, 480.0, 270.0)
    g = FrameGeometry.plan(960, 540, 480, 270)
    assert g.intrinsics_to_input(cam) == Intrinsics(250.0, 250.0, 240.0, 135.0, 480, 270)


def test_prepare_crops_resizes_and_reorders_into_the_given_buffer():
    frame = np.zeros((400, 300, 3), np.uint8)  # portrait
    frame[..., 0] = 255  # blue in BGR
    g = FrameGeometry.plan(300, 400, 48, 27)
    out = np.zeros((27, 48, 3), np.uint8)
    result = g.prepare(frame, out, "RGB")
    assert result is out
    assert out[..., 2].min() == 255 and out[..., 0].max() == 0  # blue is the last channel in RGB


def test_parse_intrinsics_with_and_without_resolution():
    assert parse_intrinsics("500,510,320,240") == IntrinsicsSpec(500, 510, 320, 240)
    spec = parse_intrinsics("1000,1000,960,540,1920,1080")
    assert spec.at(960, 540) == Intrinsics(500, 500, 480, 270, 960, 540)


@pytest.mark.parametrize("text, needle", [
    ("500,500,320", "expected fx,fy,cx,cy"),
    ("a,b,c,d", "must be a number"),
    ("-5,500,320,240", "positive"),
    ("500,500,320,240,0,480", "width must be a positive"),
    ("nan,500,320,240", "finite"),
])
def test_bad_intrinsics_text_is_refused_naming_the_option(text, needle):
    with pytest.raises(IntrinsicsError, match=needle) as e:
        parse_intrinsics(text)
    assert str(e.value).startswith("--intrinsics")


def test_intrinsics_files_json_matrix_and_text(tmp_path):
    (tmp_path / "a.json").write_text(json.dumps({"fx": 500, "fy": 500, "cx": 320, "cy": 240, "width": 640,
                                                 "height": 480}))
    (tmp_path / "b.json").write_text(json.dumps({"K": [[600, 0, 300], [0, 610, 200], [0, 0, 1]]}))
    (tmp_path / "c.txt").write_text("700 700 320 240\n")
    assert load_intrinsics(tmp_path / "a.json") == IntrinsicsSpec(500, 500, 320, 240, 640, 480)
    assert load_intrinsics(tmp_path / "b.json") == IntrinsicsSpec(600, 610, 300, 200)
    assert load_intrinsics(tmp_path / "c.txt") == IntrinsicsSpec(700, 700, 320, 240)


@pytest.mark.parametrize("content, needle", [
    ("{not json", "not valid JSON"),
    ('{"fx": 500}', "fy must be a finite number"),
    ('{"K": [1, 2]}', "3x3"),
    ('{"fx": 5, "fy": 5, "cx": 1, "cy": 1, "width": 640}', "both width and height"),
])
def test_bad_intrinsics_files_are_refused_naming_the_file(tmp_path, content, needle):
    path = tmp_path / "cam.json"
    path.write_text(content)
    with pytest.raises(IntrinsicsError, match=needle) as e:
        load_intrinsics(path)
    assert str(path) in str(e.value)


def test_missing_intrinsics_file(tmp_path):
    with pytest.raises(IntrinsicsError, match="not found"):
        load_intrinsics(tmp_path / "nope.json")
