"""Helpers for the runtime tests: clips and images written with OpenCV, nothing downloaded."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest


def clip_frame(i: int, width: int, height: int) -> np.ndarray:
    """Frame i of a generated clip (BGR uint8): a flat grey whose level encodes i (i * 8
    mod 256, readable after lossy coding to within a few levels) and a moving disc."""
    frame = np.full((height, width, 3), (i * 8) % 256, np.uint8)
    cx = int(width * (0.2 + 0.6 * ((i * 7) % 50) / 50))
    cv2.circle(frame, (cx, height // 2), max(3, height // 6), (40, 160, 230), -1)
    return frame


def frame_level(frame: np.ndarray) -> int:
    """The grey level clip_frame wrote (read at a corner, away from the disc)."""
    return int(np.median(frame[:4, :4]))


def write_clip(path: str | Path, frames: int = 24, width: int = 160, height: int = 90, fps: float = 30.0,
               fourcc: str | None = None) -> Path:
    """A short video: FFV1 (lossless) for .avi/.mkv, mp4v for .mp4, unless fourcc is given."""
    path = Path(path)
    code = fourcc or ("mp4v" if path.suffix == ".mp4" else "FFV1")
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*code), fps, (width, height))
    assert writer.isOpened(), f"OpenCV cannot write {path} with {code}"
    for i in range(frames):
        writer.write(clip_frame(i, width, height))
    writer.release()
    return path


def write_images(folder: str | Path, frames: int = 10, width: int = 64, height: int = 48, channels: int = 3,
                 name: str = "frame_{i}.png") -> Path:
    """An image sequence; channels 1 (grayscale), 3 or 4 (with alpha)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(frames):
        img = clip_frame(i, width, height)
        if channels == 1:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        elif channels == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2BGRA)
        cv2.imwrite(str(folder / name.format(i=i)), img)
    return folder


def _openvino_missing() -> str | None:
    from fhtp.runtime.sessions import openvino_missing

    return openvino_missing()


# The OpenVINO engine's tests run where the openvino extra is installed (`make test` installs
# it through the dev extra) and say why they are skipped elsewhere.
needs_openvino = pytest.mark.skipif(_openvino_missing() is not None,
                                    reason="openvino is not installed (pip install 'fhtp[openvino]')")

_BUNDLES: dict = {}


def tiny_bundle(tmp_path_factory, num_hands: int = 1, int8: bool = False, **overrides):
    """(bundle folder, the eval-mode PyTorch model it was exported from): a random-init
    tiny FHTP (support.small_config, k=4, K=8), exported once per test session with
    fhtp.export. Needs torch; the runtime tests that use it skip nothing else."""
    key = (num_hands, int8, tuple(sorted(overrides.items())))
    if key not in _BUNDLES:
        import torch

        from fhtp.export.exporter import export_bundle
        from fhtp.models.checkpoint import Labels
        from fhtp.models.network import FHTP
        from fhtp.models.taxonomy import load_taxonomy
        from support import small_config

        torch.manual_seed(0)
        cfg = small_config(num_hands=num_hands, **overrides)
        model = FHTP(cfg).eval()
        folder = tmp_path_factory.mktemp("bundle") / f"tiny{num_hands}{'_int8' if int8 else ''}"
        export_bundle(model, Labels.generic(cfg), load_taxonomy(), folder, int8=int8, log=lambda m: None)
        _BUNDLES[key] = (folder, model)
    return _BUNDLES[key]


DEMO_BUNDLE = Path(__file__).resolve().parents[1] / "runtime" / "demo" / "bundle"


def demo_bundle_copy(folder: str | Path, edit=None, drop: tuple[str, ...] = ()) -> Path:
    """A copy of the shipped demo bundle (an FP32 + INT8 bundle exported by an earlier fhtp,
    k=8, K=32, one hand) in `folder`; edit(manifest_dict) may change its manifest.json, and
    the files in `drop` are left out. No torch, no export: a few milliseconds."""
    import json
    import shutil

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for file in DEMO_BUNDLE.iterdir():
        if file.name not in drop:
            shutil.copyfile(file, folder / file.name)
    if edit is not None:
        manifest = json.loads((folder / "manifest.json").read_text())
        edit(manifest)
        (folder / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return folder
