"""Backbone weights come from a local file or the local cache, never the network."""
import pytest
import torch

from support import small_config
from fhtp.models.backbone import BackboneWeightsError, FrameEncoder, create_backbone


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
