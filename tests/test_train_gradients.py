"""Every trainable parameter gets a gradient at every step of both stages (single frames and
clips), for each preset and each ablation setting: what lets DistributedDataParallel run
without find_unused_parameters (a parameter left without a gradient would stop a multi-process
run at its second step)."""
from __future__ import annotations

import pytest
import torch
from clip_fixture import RandomClips, collate, one_torch_thread  # noqa: F401 (autouse fixture)
from support import small_config

from fhtp.models.config import available_presets, preset_config
from fhtp.models.network import FHTP
from fhtp.train.ablation import SETTINGS
from fhtp.train.loop import TrainStep
from fhtp.train.optim import train_preset

STAGES = {"frames": 1, "clips": None}  # TrainStep's segment_length for each stage


def parameters_without_gradient(preset: str, stage: str, **overrides) -> list[str]:
    cfg = small_config(**overrides)
    if preset != "tiny":  # the preset's own backbone and head settings, at the test's small size
        own = preset_config(preset)
        cfg = cfg.replace(backbone=own.backbone, freeze_backbone_bn=own.freeze_backbone_bn,
                          encoder_pool=own.encoder_pool, num_hands=own.num_hands)
    cfg_items = cfg.replace(clip_length=1, segment_length=1) if stage == "frames" else cfg  # one-frame items
    torch.manual_seed(0)
    model = FHTP(cfg)
    batch = collate([RandomClips(cfg_items, training=True)[i] for i in range(2)])
    # The preset's training settings (heatmap head, EMA) minus the fast paths, which change no graph.
    train_cfg = train_preset(preset).replace(lr=1e-3, amp=False, channels_last=False)
    step = TrainStep(model, train_cfg, torch.device("cpu"))
    step(batch, segment_length=STAGES[stage])
    trained = list(model.named_parameters())
    if step.heatmap is not None:
        trained += [(f"heatmap.{n}", p) for n, p in step.heatmap.named_parameters()]
    return [name for name, p in trained if p.requires_grad and p.grad is None]


@pytest.mark.parametrize("stage", list(STAGES))
@pytest.mark.parametrize("preset", available_presets())
def test_every_parameter_of_each_preset_gets_a_gradient(preset, stage):
    assert parameters_without_gradient(preset, stage) == []


@pytest.mark.parametrize("stage", list(STAGES))
@pytest.mark.parametrize("setting", SETTINGS, ids=[s.key for s in SETTINGS])
def test_every_parameter_of_each_ablation_setting_gets_a_gradient(setting, stage):
    overrides = {k: tuple(v) if isinstance(v, list) else v for k, v in setting.overrides.items()}
    assert parameters_without_gradient("tiny", stage, **overrides) == []


def test_a_multi_process_run_stops_at_the_first_step_of_a_batch_kind_that_leaves_a_parameter_without_gradient():
    from fhtp.train.loop import RunError, _train_epoch

    cfg = small_config()
    torch.manual_seed(0)
    model = FHTP(cfg)
    model.clips_only = torch.nn.Linear(2, 2)  # in the loss of clip batches alone
    clips = collate([RandomClips(cfg, training=True)[i] for i in range(2)])
    frames = collate([RandomClips(cfg.replace(clip_length=1, segment_length=1), training=True)[i] for i in range(2)])

    class Wrapper(torch.nn.Module):  # stands in for DistributedDataParallel: another module than the model
        def __init__(self):
            super().__init__()
            self.module = model

        def forward(self, *args, segment_length=None):
            out = self.module(*args, segment_length=segment_length)
            if segment_length is None:
                out["pose_raw"] = out["pose_raw"] + 0.0 * model.clips_only.weight.sum() + 0.0 * model.clips_only.bias.sum()
            return out

    def train_step(forward=None):
        return TrainStep(model, train_preset("tiny").replace(lr=1e-3), torch.device("cpu"), forward=forward)

    wrapper = Wrapper()
    # A clip step gives it a gradient; the mixed epoch's first single-frame step does not.
    with pytest.raises(RunError, match=r"^2 parameters get no gradient in the single-frame stage "
                                       r"\(clips_only\.weight, clips_only\.bias\)"):
        _train_epoch(wrapper, train_step(wrapper), [(clips, None), (clips, None), (frames, 1), (clips, None)], epoch=0)
    # Clip batches alone train, and so does one process (the forward is the model itself) on both kinds.
    assert _train_epoch(wrapper, train_step(wrapper), [(clips, None), (clips, None)], epoch=0)[1] == 2
    assert _train_epoch(model, train_step(), [(clips, None), (frames, 1)], epoch=0)[1] == 2


def test_a_multi_process_run_stops_at_its_first_step_when_a_parameter_gets_no_gradient():
    from fhtp.train.loop import RunError, _train_epoch

    cfg = small_config()
    torch.manual_seed(0)
    model = FHTP(cfg)
    model.unused = torch.nn.Linear(2, 2)  # in no loss
    batch = collate([RandomClips(cfg, training=True)[i] for i in range(2)])

    class Wrapper(torch.nn.Module):  # stands in for DistributedDataParallel: another module than the model
        def __init__(self):
            super().__init__()
            self.module = model

        def forward(self, *args, **kwargs):
            return self.module(*args, **kwargs)

    wrapper = Wrapper()
    step = TrainStep(model, train_preset("tiny").replace(lr=1e-3), torch.device("cpu"), forward=wrapper)
    with pytest.raises(RunError, match=r"2 parameters get no gradient in the clip stage \(unused\.weight, unused\.bias\)"):
        _train_epoch(wrapper, step, [(batch, None), (batch, None)], epoch=0)
    # One process (the forward is the model itself) trains it, as before.
    _, steps = _train_epoch(model, TrainStep(model, train_preset("tiny").replace(lr=1e-3), torch.device("cpu")),
                            [(batch, None)], epoch=0)
    assert steps == 1
