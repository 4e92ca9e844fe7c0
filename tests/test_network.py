"""The FHTP network: shapes, padding, and the ablation switches (paper, Table 3)."""
import pytest
import torch

from support import small_config
from fhtp.models.network import FHTP, random_text_table
from fhtp.train.losses import fhtp_loss


def make_inputs(cfg, batch=2, seed=0, pad_from=None):
    g = torch.Generator().manual_seed(seed)
    K = cfg.clip_length
    frames = torch.randint(0, 256, (batch, K, cfg.input_height, cfg.input_width, 3), generator=g, dtype=torch.uint8)
    valid = torch.ones(batch, K, dtype=torch.bool)
    if pad_from is not None:
        valid[:, pad_from:] = False
    f = 0.8 * cfg.input_width
    intrinsics = torch.tensor([[f, 0, cfg.input_width / 2 + 1], [0, f, cfg.input_height / 2 - 2], [0, 0, 1.0]])
    return frames, valid, intrinsics.expand(batch, 3, 3).clone()


def build(cfg, seed=0):
    torch.manual_seed(seed)
    return FHTP(cfg).eval()


@pytest.mark.parametrize("hands", [1, 2])
def test_output_shapes(hands):
    cfg = small_config(num_hands=hands)
    model = build(cfg)
    B, K, J = 2, cfg.clip_length, 21 * hands
    with torch.no_grad():
        out = model(*make_inputs(cfg, batch=B))
    assert out["joints2d"].shape == (B, K, J, 2)
    assert out["joints3d"].shape == (B, K, J, 3)
    assert out["depth_m"].shape == (B, K, J)
    assert out["object_logits"].shape == (B, K, cfg.num_objects)
    assert out["hand_type_logits"].shape == (B, K, hands, cfg.num_hand_types)
    assert out["token"].shape == (B, K, cfg.d_model)
    assert out["action_logits"].shape == (B, cfg.num_actions)


def test_right_only_hand_type_head_types_one_hand_of_two():
    cfg = small_config(num_hands=2, hand_type_right_only=True)
    with torch.no_grad():
        out = build(cfg)(*make_inputs(cfg))
    assert out["hand_type_logits"].shape[2] == 1 and out["joints3d"].shape[2] == 42


def test_htt_setting_has_no_hand_type_head():
    cfg = small_config(hand_type_feature="none")
    model = build(cfg)
    with torch.no_grad():
        out = model(*make_inputs(cfg))
    assert "hand_type_logits" not in out and model.hand_type_classifier is None


def test_padded_frames_change_no_output_of_real_frames():
    cfg = small_config()
    model = build(cfg)
    K = cfg.clip_length
    pad_from = K - 3  # the last segment is part real, part padding
    frames, valid, intr = make_inputs(cfg, pad_from=pad_from)
    other = frames.clone()
    other[:, pad_from:] = 255 - other[:, pad_from:]  # different content in the padded frames only
    with torch.no_grad():
        a, b = model(frames, valid, intr), model(other, valid, intr)
    for key in ("joints3d", "object_logits", "hand_type_logits", "token"):
        torch.testing.assert_close(a[key][:, :pad_from], b[key][:, :pad_from], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(a["action_logits"], b["action_logits"], rtol=1e-5, atol=1e-6)
    assert not torch.allclose(a["token"][:, pad_from:], b["token"][:, pad_from:])


def test_a_wholly_padded_segment_still_gives_finite_outputs():
    cfg = small_config()
    frames, valid, intr = make_inputs(cfg, pad_from=1)  # one real frame, then padding
    with torch.no_grad():
        out = build(cfg)(frames, valid, intr)
    assert all(torch.isfinite(v).all() for v in out.values())


def make_batch(cfg, frames, valid, intr, seed=1):
    g = torch.Generator().manual_seed(seed)
    B, K = valid.shape
    J = cfg.num_joints
    joints3d = torch.rand(B, K, J, 3, generator=g) * 0.1 + torch.tensor([0.0, 0.0, 0.45])
    fx, cx, cy = intr[:, 0, 0], intr[:, 0, 2], intr[:, 1, 2]
    x = joints3d[..., 0] * fx[:, None, None] / joints3d[..., 2] + cx[:, None, None]
    y = joints3d[..., 1] * intr[:, 1, 1][:, None, None] / joints3d[..., 2] + cy[:, None, None]
    return {
        "frames": frames, "valid": valid, "intrinsics": intr, "joints3d": joints3d,
        "joints2d": torch.stack([x, y], dim=-1),
        "joints_valid": torch.ones(B, K, cfg.num_hands, dtype=torch.bool),
        "object": torch.randint(0, cfg.num_objects, (B, K), generator=g),
        "hand_type": torch.randint(0, cfg.num_hand_types, (B, K, cfg.num_hands), generator=g),
        "action": torch.randint(0, cfg.num_actions, (B,), generator=g),
    }


def test_padded_frames_carry_no_loss():
    cfg = small_config()
    model = build(cfg)
    pad_from = cfg.clip_length - 3
    frames, valid, intr = make_inputs(cfg, pad_from=pad_from)
    batch = make_batch(cfg, frames, valid, intr)
    other = {k: v.clone() for k, v in batch.items()}
    other["joints2d"][:, pad_from:] += 50.0
    other["joints3d"][:, pad_from:, :, 2] += 0.3
    other["object"][:, pad_from:] = (other["object"][:, pad_from:] + 1) % cfg.num_objects
    other["hand_type"][:, pad_from:] = (other["hand_type"][:, pad_from:] + 1) % cfg.num_hand_types
    out = model(frames, valid, intr)
    a, b = fhtp_loss(out, batch, cfg), fhtp_loss(out, other, cfg)
    for key in ("total", "pose2d", "depth", "object", "hand_type"):
        torch.testing.assert_close(a[key], b[key])


def test_unknown_labels_are_ignored_not_read_as_class_zero():
    cfg = small_config()
    model = build(cfg)
    frames, valid, intr = make_inputs(cfg)
    batch = make_batch(cfg, frames, valid, intr)
    out = model(frames, valid, intr)
    unknown = dict(batch, object=batch["object"].clone(), hand_type=batch["hand_type"].clone())
    unknown["object"][:, :3] = -1
    unknown["hand_type"][:, :3] = -1
    as_zero = dict(batch, object=batch["object"].clone(), hand_type=batch["hand_type"].clone())
    as_zero["object"][:, :3] = 0
    as_zero["hand_type"][:, :3] = 0
    kept = dict(batch, object=batch["object"][:, 3:], hand_type=batch["hand_type"][:, 3:])
    l_unknown, l_zero = fhtp_loss(out, unknown, cfg), fhtp_loss(out, as_zero, cfg)
    expected_obj = torch.nn.functional.cross_entropy(out["object_logits"][:, 3:].flatten(0, 1), kept["object"].flatten())
    torch.testing.assert_close(l_unknown["object"], expected_obj)
    assert not torch.isclose(l_unknown["object"], l_zero["object"])
    assert not torch.isclose(l_unknown["hand_type"], l_zero["hand_type"])


def action_with_table(cfg, table_seed):
    torch.manual_seed(0)
    model = FHTP(cfg, text_table=random_text_table(cfg.num_hand_types, cfg.text_dim, seed=table_seed)).eval()
    with torch.no_grad():
        return model(*make_inputs(cfg))["action_logits"]


def test_the_text_table_reaches_the_action_only_in_text_mode():
    text = small_config(hand_type_feature="text")
    assert not torch.allclose(action_with_table(text, 1), action_with_table(text, 2))
    for feature in ("probs", "aux", "none"):
        cfg = small_config(hand_type_feature=feature)
        torch.manual_seed(0)
        a = FHTP(cfg).eval()
        with torch.no_grad():
            out = a(*make_inputs(cfg))["action_logits"]
        assert "hand_type_text_table" not in dict(a.named_buffers())
        assert torch.isfinite(out).all()


def perturbed_action(cfg, perturb):
    torch.manual_seed(0)
    model = FHTP(cfg).eval()
    inputs = make_inputs(cfg)
    with torch.no_grad():
        before = model(*inputs)["action_logits"]
        perturb(model)
        after = model(*inputs)["action_logits"]
    return before, after


def _scale_last(module):
    module.weight.mul_(3.0)
    module.bias.add_(0.5)


CUE_PERTURBATIONS = {
    "pose": lambda m: _scale_last(m.pose_head[4]),
    "object": lambda m: _scale_last(m.object_classifier),
    "hand_type": lambda m: _scale_last(m.hand_type_classifier),
}


@pytest.mark.parametrize("cue", ["pose", "object"])
def test_removing_a_cue_cuts_its_head_from_the_action(cue):
    with_cue = small_config()
    without = small_config(global_cues=tuple(c for c in with_cue.global_cues if c != cue))
    before, after = perturbed_action(with_cue, CUE_PERTURBATIONS[cue])
    assert not torch.allclose(before, after)
    before, after = perturbed_action(without, CUE_PERTURBATIONS[cue])
    torch.testing.assert_close(before, after)


@pytest.mark.parametrize("feature, reaches_action", [("text", True), ("probs", True), ("aux", False)])
def test_the_hand_type_head_reaches_the_action_only_as_a_cue(feature, reaches_action):
    cfg = small_config(hand_type_feature=feature)
    # Perturb the logits without changing their argmax for text mode: scale by a large factor.
    before, after = perturbed_action(cfg, lambda m: m.hand_type_classifier.bias.add_(
        torch.linspace(-2, 2, m.hand_type_classifier.bias.numel())))
    assert (not torch.allclose(before, after)) == reaches_action


def test_removing_the_image_cue_cuts_f_h_from_the_action():
    def freeze_heads(m):
        # With every head constant, F_H can reach the action only as the image cue.
        for head in (m.pose_head[4], m.object_classifier, m.hand_type_classifier):
            head.weight.zero_()

    for cues, reaches in ((("hand_feature", "pose", "object"), True), (("pose", "object"), False)):
        cfg = small_config(global_cues=cues)
        torch.manual_seed(0)
        model = FHTP(cfg).eval()
        with torch.no_grad():
            freeze_heads(model)
            frames, valid, intr = make_inputs(cfg, seed=0)
            a = model(frames, valid, intr)["action_logits"]
            b = model(make_inputs(cfg, seed=5)[0], valid, intr)["action_logits"]
        assert (not torch.allclose(a, b)) == reaches, cues


def test_hand_type_can_read_the_image_feature_as_the_official_code_does():
    cfg = small_config(hand_type_input="image")
    torch.manual_seed(0)
    model = FHTP(cfg).eval()
    features = torch.randn(2, cfg.segment_length, cfg.d_model)
    valid = torch.ones(2, cfg.segment_length, dtype=torch.bool)
    intr = make_inputs(cfg)[2]
    with torch.no_grad():
        out = model.local_step(features, valid, intr)
        expected = model.hand_type_classifier(features).view_as(out["hand_type_logits"])
    torch.testing.assert_close(out["hand_type_logits"], expected)


def test_frozen_batchnorm_keeps_backbone_statistics_in_training():
    cfg = small_config(freeze_backbone_bn=True)
    model = FHTP(cfg).train()
    bns = [m for m in model.encoder.backbone.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert bns and all(not m.training for m in bns)
    before = bns[0].running_mean.clone()
    model(*make_inputs(cfg))
    torch.testing.assert_close(bns[0].running_mean, before)
    assert FHTP(small_config(freeze_backbone_bn=False)).train().encoder.backbone.training
