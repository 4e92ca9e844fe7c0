"""Training on the CPU's fast paths: bf16 autocast and channels-last match float32 training,
the cosine schedule and the EMA of the weights behave as documented, and bit-exact resume
holds with both."""
from __future__ import annotations

import pytest
import torch
from clip_fixture import RandomClips, collate, one_torch_thread  # noqa: F401 (autouse fixture)
from safetensors.torch import load_file
from support import small_config

from fhtp.models.network import FHTP
from fhtp.models.taxonomy import load_taxonomy
from fhtp.train.loop import ModelEMA, TrainStep, amp_available, fit
from fhtp.train.optim import TrainConfig, lr_factor

bf16_cpu = pytest.mark.skipif(not (torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported()),
                              reason="this CPU has no bfloat16 instructions")


def model_and_batch(seed: int = 0):
    cfg = small_config(dropout=0.0)
    torch.manual_seed(seed)
    model = FHTP(cfg)
    batch = collate([RandomClips(cfg, training=True)[i] for i in range(2)])
    return model, batch


def step(model, batch, steps: int = 1, **train) -> list[float]:
    run = TrainStep(model, TrainConfig(lr=1e-3, **train), torch.device("cpu"))
    return [run(batch)["total"] for _ in range(steps)]


@bf16_cpu
def test_a_few_bf16_channels_last_steps_lower_the_loss():
    model, batch = model_and_batch()
    losses = step(model, batch, steps=6, amp=True, channels_last=True)
    assert losses[-1] < 0.9 * losses[0], losses


@bf16_cpu
def test_one_bf16_step_stays_close_to_the_float32_step():
    fp32, batch = model_and_batch()
    bf16, _ = model_and_batch()
    loss32 = step(fp32, batch)[0]
    loss16 = step(bf16, batch, amp=True, channels_last=True)[0]
    assert loss16 == pytest.approx(loss32, rel=2e-2)
    # The gradient the step applied (TrainStep leaves it in .grad): the same direction.
    g32 = torch.cat([p.grad.flatten() for p in fp32.parameters() if p.grad is not None])
    g16 = torch.cat([p.grad.flatten() for p in bf16.parameters() if p.grad is not None])
    assert torch.nn.functional.cosine_similarity(g32, g16, dim=0) > 0.9  # bf16 keeps 8 bits: noisy, never another direction


def test_channels_last_float32_is_the_same_computation():
    a, batch = model_and_batch()
    b, _ = model_and_batch()
    la, lb = step(a, batch, steps=2)[1], step(b, batch, steps=2, channels_last=True)[1]
    assert lb == pytest.approx(la, rel=1e-4)


def test_amp_on_a_cpu_without_bf16_is_a_notice_and_float32(monkeypatch):
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False)
    lines = []
    assert amp_available(torch.device("cpu"), log=lines.append) is False
    assert len(lines) == 1 and "float32" in lines[0]


def test_cosine_schedule_warms_up_then_decays_to_the_floor():
    cfg = TrainConfig(epochs=4, schedule="cosine", warmup_epochs=1, min_lr_ratio=0.05)
    factors = [lr_factor(cfg, s, total_steps=40, warmup_steps=10) for s in range(40)]
    assert factors[0] == pytest.approx(0.1) and factors[9] == pytest.approx(1.0)
    assert all(x >= y for x, y in zip(factors[9:], factors[10:]))  # monotone decay after warm-up
    assert lr_factor(cfg, 40, 40, 10) == pytest.approx(0.05)


def test_a_new_epoch_count_keeps_the_share_of_single_frame_epochs_unless_given():
    cfg = TrainConfig(epochs=8, frame_epochs=4, schedule="cosine", warmup_epochs=0.25, lr=2e-3)
    assert (cfg.with_epochs(6).epochs, cfg.with_epochs(6).frame_epochs) == (6, 3)
    assert cfg.with_epochs(6, 5).frame_epochs == 5 and cfg.with_epochs(None).frame_epochs == 4
    assert cfg.with_epochs(4, batch_size=2).batch_size == 2
    assert cfg.with_epochs(6).schedule_text() == "3 single-frame + 3 clip epochs, lr 0.002, 0.25-epoch warm-up, cosine to 2e-05"
    assert TrainConfig(epochs=45).schedule_text() == "45 epochs, lr 3e-05, /10 every 15 epochs"


def test_ema_follows_the_weights_with_the_warm_up_ramp():
    model, _ = model_and_batch()
    ema = ModelEMA(model, decay=0.99)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(1.0)
    ema.update(model)  # first update: d = 2 / 11
    p_model = next(model.parameters())
    p_ema = next(ema.module.parameters())
    assert torch.allclose(p_ema, p_model - 2 / 11, atol=1e-6)


class Interrupted(Exception):
    pass


def test_an_interrupted_run_with_cosine_and_ema_resumes_bit_exactly(tmp_path):
    def run(run_dir, resume=False, stop_after=None):
        cfg = small_config(dropout=0.1)
        torch.manual_seed(0)
        model = FHTP(cfg)
        train_set, val_set = RandomClips(cfg, training=True), RandomClips(cfg, training=False)
        tc = TrainConfig(epochs=3, batch_size=2, lr=1e-3, workers=0, seed=3, schedule="cosine",
                         warmup_epochs=0.5, ema_decay=0.9)

        def log(line):
            if stop_after and line.startswith(f"epoch {stop_after}/"):
                raise Interrupted  # after the epoch's files are written, as a kill would

        fit(model, train_set, val_set, tc, run_dir, labels=train_set.labels, taxonomy=load_taxonomy(),
            extra={}, resume=resume, collate_fn=collate, progress=False, log=log)

    run(tmp_path / "straight")
    with pytest.raises(Interrupted):
        run(tmp_path / "split", stop_after=2)
    run(tmp_path / "split", resume=True)
    for name in ("last.safetensors", "best.safetensors"):
        a, b = load_file(tmp_path / "straight" / name), load_file(tmp_path / "split" / name)
        assert all(torch.equal(a[k], b[k]) for k in a), name
