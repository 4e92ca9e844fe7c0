"""HTT's 2.5D decoding: known 3D joints survive encode -> decode through the intrinsics."""
import torch

from fhtp.models.config import preset_config
from fhtp.models.pose import decode_joints, encode_joints, raw_from_2d_depth


def fpha_intrinsics_at(width, height):
    s = width / 1920.0
    return torch.tensor([[1395.749023 * s, 0, 935.732544 * s], [0, 1395.749268 * s, 540.681030 * height / 1080.0],
                         [0, 0, 1.0]], dtype=torch.float64)


def test_joints_round_trip_through_the_intrinsics_within_1e_5():
    for preset in ("paper-fpha", "tiny"):
        cfg = preset_config(preset)
        g = torch.Generator().manual_seed(3)
        joints3d = (torch.rand(4, 21, 3, generator=g, dtype=torch.float64) - 0.5) * torch.tensor([0.3, 0.2, 0.2],
                                                                                                  dtype=torch.float64)
        joints3d[..., 2] += 0.5
        intr = fpha_intrinsics_at(cfg.input_width, cfg.input_height)
        raw = encode_joints(joints3d, intr, cfg)
        back = decode_joints(raw, intr, cfg)
        assert (back["joints3d"] - joints3d).abs().max() < 1e-5
        torch.testing.assert_close(back["depth_m"], joints3d[..., 2])


def test_decoding_follows_htt_conventions():
    cfg = preset_config("paper-fpha")
    intr = fpha_intrinsics_at(480, 270)
    raw = torch.tensor([[[0.0, 0.0, 0.0], [1.0, -0.5, 2.0]]], dtype=torch.float64)
    out = decode_joints(raw, intr, cfg)
    # 2D is 100 (u, v) around the image centre (240, 135), not the principal point.
    torch.testing.assert_close(out["joints2d"][0], torch.tensor([[240.0, 135.0], [340.0, 85.0]], dtype=torch.float64))
    fx = intr[0, 0]
    torch.testing.assert_close(out["depth_m"][0], torch.stack([0.4 + 0 * fx, fx * 2.0 * 1e-4 + 0.4]))
    # Y uses fx, not fy (HTT).
    z = out["depth_m"][0, 1]
    torch.testing.assert_close(out["joints3d"][0, 1, 1], (85.0 - intr[1, 2]) * z / fx)


def test_training_targets_invert_the_decoding():
    cfg = preset_config("tiny")
    intr = fpha_intrinsics_at(cfg.input_width, cfg.input_height)
    joints2d = torch.tensor([[[10.0, 20.0], [150.0, 90.0]]], dtype=torch.float64)
    depth = torch.tensor([[0.35, 0.62]], dtype=torch.float64)
    out = decode_joints(raw_from_2d_depth(joints2d, depth, intr, cfg), intr, cfg)
    torch.testing.assert_close(out["joints2d"], joints2d)
    torch.testing.assert_close(out["depth_m"], depth)


def test_a_focal_scaled_offset_round_trips_and_equals_htt_at_its_focal_length():
    base = preset_config("tiny", depth_offset_fx_ratio=0.0)  # HTT's constant offset
    intr = fpha_intrinsics_at(base.input_width, base.input_height)
    fx = float(intr[0, 0])
    cfg = preset_config("tiny", depth_offset_fx_ratio=fx / base.input_width)
    g = torch.Generator().manual_seed(5)
    raw = torch.randn(3, 21, 3, generator=g, dtype=torch.float64)
    torch.testing.assert_close(decode_joints(raw, intr, cfg)["joints3d"], decode_joints(raw, intr, base)["joints3d"])
    zoomed = intr.clone()
    zoomed[:2] *= 1.2
    joints3d = decode_joints(raw, zoomed, cfg)["joints3d"]
    assert (decode_joints(encode_joints(joints3d, zoomed, cfg), zoomed, cfg)["joints3d"] - joints3d).abs().max() < 1e-5


def test_a_zoom_keeps_the_depth_target_of_a_focal_scaled_offset_and_moves_htts():
    """A hand at depth z seen through a camera zoomed by a looks like one at depth z / a through
    the original camera (the same 2D joints): with the offset scaled by fx both get the same raw
    depth target, so the image decides it; HTT's constant offset gives them different targets."""
    base = preset_config("tiny", depth_offset_fx_ratio=0.0)
    intr = fpha_intrinsics_at(base.input_width, base.input_height)
    cfg = preset_config("tiny", depth_offset_fx_ratio=float(intr[0, 0]) / base.input_width)
    zoom = 1.2
    zoomed = intr.clone()
    zoomed[:2] *= zoom
    zoomed[:2, 2] = intr[:2, 2]  # about the principal point
    depth = torch.tensor([[0.45, 0.5]], dtype=torch.float64)
    joints2d = torch.tensor([[[100.0, 60.0], [140.0, 80.0]]], dtype=torch.float64)
    same = raw_from_2d_depth(joints2d, depth, zoomed, cfg)[..., 2]
    torch.testing.assert_close(same, raw_from_2d_depth(joints2d, depth / zoom, intr, cfg)[..., 2])
    htt_gap = (raw_from_2d_depth(joints2d, depth, zoomed, base) - raw_from_2d_depth(joints2d, depth / zoom, intr, base))[..., 2]
    # In metres at the original focal length: 0.4 m * (1 - 1 / zoom), about 67 mm.
    torch.testing.assert_close(htt_gap * float(intr[0, 0]) * base.depth_scale,
                               torch.full_like(htt_gap, 0.4 * (1 - 1 / zoom)))
