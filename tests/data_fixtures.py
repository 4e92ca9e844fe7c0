"""Tiny generated trees for the data-layer tests (FPHA and H2O layouts), made once per
test session with fhtp-synth's Python API, plus helpers to copy and corrupt them."""
from __future__ import annotations

import shutil
from pathlib import Path

FPHA_ARGS = dict(format="fpha", subjects=2, test_subjects=1, sequences_per_action=2, seed=0,
                 actions=("open_juice_bottle", "pour_milk", "drink_soda_can"), frame_size=(96, 54), duration_scale=0.2)
H2O_ARGS = dict(format="h2o", subjects=4, test_subjects=1, sequences_per_action=3, seed=0,
                actions=("open_juice_bottle", "pour_juice_bottle"), frame_size=(64, 36), duration_scale=0.2)
NATIVE_ARGS = dict(format="fpha", subjects=2, test_subjects=1, sequences_per_action=1, seed=3,
                   actions=("pour_juice_bottle",), duration_scale=0.12)


def make_tree(tmp_path_factory, name: str, **kwargs) -> Path:
    """Generate (once per session) and return a tree under the session's base temp dir."""
    from fhtp.train.data.synth.generate import SynthConfig, generate

    root = tmp_path_factory.getbasetemp() / f"data-{name}"
    if not (root / "synth_summary.json").is_file():
        generate(SynthConfig(out=str(root), **kwargs), overwrite=True)
    return root


def copy_tree(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def small_cfg(num_hands: int = 1, **over):
    """A tiny config for clip tests: 64x36 input, K = 8 frames at spacing 2."""
    from fhtp.models.config import preset_config

    base = dict(input_width=64, input_height=36, segment_length=4, clip_length=8, spacing=2, num_hands=num_hands,
                text_encoder="onehot")
    base.update(over)
    return preset_config("tiny", **base)
