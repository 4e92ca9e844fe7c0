"""Backbone weights come from a local file or the local cache, never the network."""
import pytest
import torch

from support import small_config
from fhtp.models.backbone import BackboneWeightsError, FrameEncoder, create_backbone
from fhtp.models.config import ConfigError


def test_pretrained_backbone_loads_from_a_local_file(tmp_path):
    from safetensors.torch import save_file

    torch.manual_seed(1)
    source = create_backbone(small_config())
    path = tmp_path / "backbone.safetensors"
    save_file({k: v.contiguous() for k, v in source.state_dict().items()}, str(path))
    torch.manual_seed(2)
    loaded = create_backbone(small_config(backbone_pretrained=str(path)))
    for key, value in source.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[key], value)


@pytest.mark.parametrize("value, message", [("/nonexistent/weights.pth", "file not found"),
                                            ("cache", "no local copy")])
def test_missing_backbone_weights_give_one_line_errors(value, message, tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HOME", str(tmp_path))  # an empty cache
    with pytest.raises(BackboneWeightsError, match=message) as err:
        create_backbone(small_config(backbone_pretrained=value))
    assert "\n" not in str(err.value) and "backbone_pretrained" in str(err.value)


def test_weights_of_another_architecture_are_refused(tmp_path):
    from safetensors.torch import save_file

    path = tmp_path / "other.safetensors"
    save_file({"conv.weight": torch.zeros(1)}, str(path))
    with pytest.raises(BackboneWeightsError, match="do not fit"):
        create_backbone(small_config(backbone_pretrained=str(path)))


def test_the_encoder_projects_to_d_model():
    cfg = small_config()
    out = FrameEncoder(cfg).eval()(torch.zeros(2, 3, cfg.input_height, cfg.input_width))
    assert out.shape == (2, cfg.d_model)


@pytest.mark.parametrize("attention_maps", [0, 4])
def test_every_backbone_parameter_is_used(attention_maps):
    # Dead parameters (e.g. MobileNetV3's conv_head) would sit in every checkpoint and leave
    # DistributedDataParallel with gradients it never averages.
    cfg = small_config(encoder_attention_maps=attention_maps)
    encoder = FrameEncoder(cfg).train()
    encoder(torch.rand(2, 3, cfg.input_height, cfg.input_width)).sum().backward()
    unused = [name for name, p in encoder.named_parameters() if p.grad is None]
    assert unused == []


@pytest.mark.parametrize("pool, layout_matters", [("avg", False), ("flatten", True)])
def test_only_flatten_pooling_keeps_the_layout_of_the_frame(pool, layout_matters):
    cfg = small_config(encoder_pool=pool, encoder_flatten_channels=8)
    torch.manual_seed(0)
    encoder = FrameEncoder(cfg).eval()
    assert encoder(torch.zeros(3, 3, cfg.input_height, cfg.input_width)).shape == (3, cfg.d_model)
    # The same final feature map with its content moved across the frame.
    fmap = encoder.backbone.forward_features(torch.rand(1, 3, cfg.input_height, cfg.input_width))
    moved = torch.cat([fmap, fmap.roll(1, dims=-1)])
    encoder.backbone.forward_features = lambda images: moved
    with torch.no_grad():
        out = encoder(torch.zeros(2, 3, cfg.input_height, cfg.input_width))
    assert torch.allclose(out[0], out[1], atol=1e-5) != layout_matters


def test_an_unknown_pooling_is_refused():
    with pytest.raises(ConfigError, match="encoder_pool"):
        small_config(encoder_pool="max")


def test_attention_pooling_reads_the_stride_16_map():
    cfg = small_config(encoder_attention_maps=4, encoder_attention_channels=8)
    torch.manual_seed(0)
    encoder = FrameEncoder(cfg).eval()
    images = torch.rand(1, 3, cfg.input_height, cfg.input_width)
    fmap, (mid,) = encoder.backbone.forward_intermediates(images, indices=[encoder.attention_stage])
    assert mid.shape[-2:] == (-(-cfg.input_height // 16), -(-cfg.input_width // 16))
    # The same final map twice, with two different stride-16 maps: only attention pooling sees them.
    encoder.backbone.forward_intermediates = lambda images, indices: (fmap.expand(2, -1, -1, -1),
                                                                     [torch.cat([mid, mid.flip(-1)])])
    with torch.no_grad():
        out = encoder(torch.zeros(2, 3, cfg.input_height, cfg.input_width))
    assert out.shape == (2, cfg.d_model)
    assert not torch.allclose(out[0], out[1], atol=1e-5)


def test_a_negative_number_of_attention_maps_is_refused():
    with pytest.raises(ConfigError, match="encoder_attention_maps"):
        small_config(encoder_attention_maps=-1)


def test_a_finer_output_stride_dilates_the_stages_past_it():
    # ResNet-18 has no global pooling inside its stages, so the dilated network's map at every
    # other cell is exactly the original's: the same weights see the same pixels.
    base = dict(backbone="resnet18", input_width=128, input_height=128)
    torch.manual_seed(0)
    original = create_backbone(small_config(**base)).eval()
    dilated = create_backbone(small_config(**base, backbone_output_stride=16)).eval()
    dilated.load_state_dict(original.state_dict())
    images = torch.randn(1, 3, 128, 128)
    with torch.no_grad():
        coarse, fine = original.forward_features(images), dilated.forward_features(images)
    assert coarse.shape[-2:] == (4, 4) and fine.shape[-2:] == (8, 8)
    torch.testing.assert_close(fine[..., ::2, ::2], coarse, atol=1e-5, rtol=1e-4)


def test_the_flattened_map_follows_the_output_stride():
    cfg = small_config(backbone_output_stride=16, encoder_flatten_channels=8)
    encoder = FrameEncoder(cfg)
    h, w = -(-cfg.input_height // 16), -(-cfg.input_width // 16)
    assert encoder.proj.in_features == 8 * h * w


def test_an_unsupported_output_stride_is_refused():
    with pytest.raises(ConfigError, match="backbone_output_stride"):
        small_config(backbone_output_stride=4)


def test_a_backbone_that_downsamples_by_pooling_past_the_output_stride_is_refused():
    with pytest.raises(ConfigError, match="backbone_output_stride=16: backbone densenet121 downsamples by pooling"):
        create_backbone(small_config(backbone="densenet121", backbone_output_stride=16))
