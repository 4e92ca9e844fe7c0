"""One small generated FPHA-format tree per test session, shared by the end-to-end tests
(training, evaluation, DDP): 3 subjects (1 held out), 2 actions, 5 short sequences each
(subject 1 trains, 2 validates), frames at 96x54."""
from __future__ import annotations

from pathlib import Path

TREE_ARGS = dict(format="fpha", subjects=3, test_subjects=1, sequences_per_action=5,
                 actions=("open_juice_bottle", "pour_milk"), frame_size=(96, 54), duration_scale=0.15, seed=0)

# The tiny preset shrunk for tests: --set overrides, as fhtp-train takes them. The input has
# the tree's 16:9 aspect, so the runtime (which centre-crops to the input's aspect) and the data
# layer (which resizes the whole frame) see the same pixels.
SMALL_SETS = ["input_width=64", "input_height=36", "d_model=32", "num_heads=2", "ff_dim=64", "segment_length=4",
              "clip_length=8", "text_encoder=onehot", "pose_scale_px=16", "dropout=0.0"]


def small_fpha_tree(tmp_path_factory) -> Path:
    from fhtp.train.data.synth.generate import SynthConfig, generate

    root = tmp_path_factory.getbasetemp() / "synth-fpha-small"
    if not (root / "synth_summary.json").is_file():
        generate(SynthConfig(out=str(root), **TREE_ARGS), overwrite=True)
    return root
