"""The skin re-colouring of the training augmentation: which gain it draws, where its masks
lie, which pixels it changes, and that a dataset without skin colours refuses it."""
from __future__ import annotations

import numpy as np
import pytest

from data_fixtures import FPHA_ARGS, small_cfg

from fhtp.models.checkpoint import Labels
from fhtp.models.taxonomy import load_taxonomy
from fhtp.train.data.augment import AugmentConfig, SkinColour, hand_masks, recolour_skin, sample_skin_gain
from fhtp.train.data.dataset import ClipDataset, DatasetInfo, open_dataset
from fhtp.train.data.sequences import DataError
from fhtp.train.data.synth.generate import skin_tone_for
from fhtp.train.data.synth.scene import SKIN_TONES

# No photometric change and no blur: what differs between two draws is the re-colouring alone.
NEUTRAL = dict(brightness=0.0, contrast=0.0, saturation=0.0, hue_deg=0.0, blur_prob=0.0)
RADII = tuple([0.02] + [0.01] * 20)


def test_the_gain_takes_the_skin_to_another_tone_of_the_palette():
    skin = SkinColour(SKIN_TONES[2], 2, RADII)
    cfg = AugmentConfig(skin_tone_prob=1.0)
    targets = set()
    for seed in range(40):
        gain = sample_skin_gain(np.random.default_rng(seed), cfg, skin, SKIN_TONES)
        target = tuple(int(round(c * g)) for c, g in zip(skin.rgb, gain))
        assert target in SKIN_TONES and target != SKIN_TONES[2]
        targets.add(target)
    assert len(targets) == len(SKIN_TONES) - 1  # every other tone is drawn


def test_a_zero_share_draws_nothing_so_older_runs_keep_their_random_streams():
    rng = np.random.default_rng(5)
    assert sample_skin_gain(rng, AugmentConfig(), SkinColour(SKIN_TONES[0], 0, RADII), SKIN_TONES) is None
    assert rng.random() == np.random.default_rng(5).random()


def test_the_share_of_recoloured_clips_follows_the_setting():
    cfg = AugmentConfig(skin_tone_prob=0.3)
    skin = SkinColour(SKIN_TONES[4], 4, RADII)
    drawn = [sample_skin_gain(np.random.default_rng(s), cfg, skin, SKIN_TONES) is not None for s in range(1000)]
    assert abs(np.mean(drawn) - 0.3) < 0.05


def _straight_hand(z: float = 0.4) -> np.ndarray:
    """(21, 3) metres: a flat hand pointing up the image, fingers side by side."""
    j = np.zeros((21, 3))
    j[0] = (0.0, 0.05, z)
    for finger in range(5):
        x = (finger - 2) * 0.02
        for k in range(4):
            j[1 + 4 * finger + k] = (x, 0.0 - 0.025 * k, z)
    return j


def test_the_masks_cover_the_joints_and_nothing_far_from_them():
    K = np.array([[200.0, 0, 96], [0, 200.0, 54], [0, 0, 1]])
    j3 = _straight_hand()[None].astype(np.float32)
    j2 = (j3[..., :2] / j3[..., 2:] * 200.0 + [96, 54]).astype(np.float32)
    masks = hand_masks(j2, j3, np.ones((1, 1), bool), K, 1, 108, 192, RADII)
    assert masks.shape == (1, 108, 192)
    for u, v in np.round(j2[0]).astype(int):
        assert masks[0, v, u] > 0.9
    assert masks[0, :, :40].max() == 0 and masks[0, :, 150:].max() == 0  # 2 cm right of the little finger and beyond
    # The forearm: below the wrist, along the hand's axis.
    assert masks[0, 54 + 25 + 10, 96] > 0.9
    # An invalid hand draws nothing.
    assert hand_masks(j2, j3, np.zeros((1, 1), bool), K, 1, 108, 192, RADII).max() == 0


def test_recolouring_changes_skin_and_leaves_the_gripped_object_and_the_background():
    skin, target = SKIN_TONES[1], SKIN_TONES[5]
    gain = tuple(t / s for t, s in zip(target, skin))
    frames = np.zeros((1, 4, 4, 3), np.uint8)
    frames[0, 0, :] = [int(c * 0.8) for c in skin]  # skin in shade
    frames[0, 1, :] = (230, 200, 40)  # a yellow bottle in the grip
    frames[0, 2, :] = (180, 180, 180)  # a grey table between the fingers
    frames[0, 3, :] = skin  # skin, outside the mask
    masks = np.ones((1, 4, 4), np.float32)
    masks[0, 3] = 0.0
    before = frames.copy()
    recolour_skin(frames, masks, gain, skin)
    expect = before[0, 0].astype(float) * np.asarray(gain)
    assert np.abs(frames[0, 0] - expect).max() <= 1.0
    assert (frames[0, 1:] == before[0, 1:]).all()


def _recoloured_pair(root, hands):
    cfg = small_cfg(num_hands=hands, input_width=128, input_height=72)
    plain = open_dataset("synth", root, "train", cfg, training=True, augment=AugmentConfig(**NEUTRAL))
    tinted = open_dataset("synth", root, "train", cfg, training=True,
                          augment=AugmentConfig(skin_tone_prob=1.0, **NEUTRAL))
    return plain, tinted


@pytest.mark.parametrize("data,hands", [("fpha", 1), ("h2o", 2)])
def test_a_recoloured_clip_differs_only_on_its_hands(fpha_tree, h2o_tree, data, hands):
    plain, tinted = _recoloured_pair(fpha_tree if data == "fpha" else h2o_tree, hands)
    changed_frames = 0
    for i in range(0, len(plain), max(1, len(plain) // 4)):
        a, b = plain[i], tinted[i]
        for key in ("joints2d", "joints3d", "joints_valid", "intrinsics", "hand_type", "object"):
            assert (a[key] == b[key]).all(), key
        fa, fb = a["frames"].numpy().astype(int), b["frames"].numpy().astype(int)
        for k in range(len(fa)):
            diff = np.abs(fa[k] - fb[k]).sum(-1) > 0
            if not diff.any():
                continue
            changed_frames += 1
            ys, xs = np.nonzero(diff)
            hand = np.repeat(a["joints_valid"][k].numpy(), 21)
            assert hand.any(), "a frame without a valid hand was re-coloured"
            uv, z = a["joints2d"][k].numpy()[hand], a["joints3d"][k].numpy()[hand, 2]
            # The hands' box, grown by the forearm's skin (7 cm) and the wrist's width, at the nearest joint.
            grow = float(a["intrinsics"][0, 0]) * 0.1 / z.min()
            lo, hi = uv.min(0) - grow, uv.max(0) + grow
            assert lo[0] <= xs.min() and xs.max() <= hi[0] and lo[1] <= ys.min() and ys.max() <= hi[1]
    assert changed_frames > 0


def test_the_tree_subjects_skin_colours_come_from_the_generator(fpha_tree):
    ds = open_dataset("synth", fpha_tree, "train", small_cfg(), training=True)
    assert set(ds.skin) == {r.subject for r in ds.records}
    for name, colour in ds.skin.items():
        assert colour.tone == skin_tone_for(FPHA_ARGS["seed"], int(name.split("_")[1]))
        assert np.abs(np.subtract(SKIN_TONES[colour.tone], colour.rgb)).max() <= 30  # the tone, jittered
        assert len(colour.joint_radii_m) == 21


def test_a_skin_tone_override_is_the_subjects_tone_for_the_recolouring(tmp_path):
    from fhtp.train.data.synth.generate import SynthConfig, generate

    darkest = len(SKIN_TONES) - 1
    assert skin_tone_for(FPHA_ARGS["seed"], 1) != darkest
    root = tmp_path / "probe"
    generate(SynthConfig(out=str(root), skin_tones=((1, darkest),), **FPHA_ARGS), overwrite=True)
    ds = open_dataset("synth", root, "train", small_cfg(), training=True)
    assert ds.skin["Subject_1"].tone == darkest


def test_data_without_skin_colours_refuses_recolouring(fpha_tree):
    info = DatasetInfo("fpha", 1, Labels(["a"], ["o"], load_taxonomy().names), {})
    with pytest.raises(DataError, match="skin_tone_prob"):
        ClipDataset([], info, small_cfg(), training=True, augment=AugmentConfig(skin_tone_prob=0.5))
    # The real FPHA layout's reader knows no skin colours either.
    with pytest.raises(DataError, match="--data synth"):
        open_dataset("fpha", fpha_tree, "train", small_cfg(), training=True, augment=AugmentConfig(skin_tone_prob=0.5))
