"""The hand-type text table of an official FHTP checkpoint, rebuilt from its clip_model.* weights.

The official model computes its text features once at start-up (clip.encode_text on the
tokenised label names) and never stores them, but the whole CLIP model sits in its
state_dict under `clip_model.*`: OpenAI's ViT-B/32 layout, which open_clip's
`ViT-B-32-quickgelu` shares key for key (about two thirds of the tensors float16, as
clip.load leaves them on a GPU). Those weights never receive a gradient in the official
training (the features are computed once, detached), so they are the CLIP the official
model embedded its labels with.

Every clip_model.* key is checked against the open_clip architecture (name and shape);
the image tower is checked and then left out; scripted-model extras are ignored.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from ..text_table import TextTable, clip_text_keys, clip_text_table
from .layout import CLIP_PREFIX, OfficialImportError

CLIP_ARCH = "ViT-B-32-quickgelu"
# Entries a TorchScript CLIP (clip.load(jit=True)) keeps in its state dict; not weights.
SCRIPTED_EXTRAS = ("input_resolution", "context_length", "vocab_size")


@dataclass(frozen=True)
class ClipWeights:
    """What the clip_model.* part of a checkpoint held."""

    num_tensors: int
    num_float16: int
    num_text: int  # tensors of the text tower (the ones the table uses)
    extras: tuple[str, ...]  # scripted-model extras found and ignored


def split_clip_state(state: dict[str, torch.Tensor]) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """(the clip_model.* tensors with the prefix removed, everything else)."""
    clip = {k[len(CLIP_PREFIX):]: v for k, v in state.items() if k.startswith(CLIP_PREFIX)}
    rest = {k: v for k, v in state.items() if not k.startswith(CLIP_PREFIX)}
    return clip, rest


def _meta_clip():
    """The open_clip architecture without allocating or initialising its 151M parameters."""
    import logging

    import open_clip

    factory_log = logging.getLogger("open_clip.factory")
    level = factory_log.level
    factory_log.setLevel(logging.ERROR)  # "no pretrained weights loaded": expected, the weights come from the file
    try:
        with torch.device("meta"):
            return open_clip.create_model(CLIP_ARCH, pretrained=None, device="meta")
    finally:
        factory_log.setLevel(level)


def check_clip_state(clip_state: dict[str, torch.Tensor], source: str):
    """Check every key and shape against open_clip's ViT-B-32-quickgelu; (meta model, ClipWeights).

    Raises OfficialImportError listing the unmapped, missing and mismatched keys.
    """
    model = _meta_clip()
    own = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    extras = tuple(k for k in SCRIPTED_EXTRAS if k in clip_state)
    given = {k: v for k, v in clip_state.items() if k not in SCRIPTED_EXTRAS}
    problems = [f"unmapped {CLIP_PREFIX}{k}" for k in sorted(set(given) - set(own))]
    problems += [f"missing {CLIP_PREFIX}{k}" for k in sorted(set(own) - set(given))]
    problems += [f"mismatched {CLIP_PREFIX}{k} {tuple(given[k].shape)} vs {CLIP_ARCH} {own[k]}"
                 for k in sorted(set(own) & set(given)) if tuple(given[k].shape) != own[k]]
    if problems:
        raise OfficialImportError(f"{source}: clip_model.* is not OpenAI's ViT-B/32 ({len(problems)} problem(s)): "
                                  f"{'; '.join(problems[:6])}{' ...' if len(problems) > 6 else ''}")
    text_keys = clip_text_keys(model)
    weights = ClipWeights(num_tensors=len(given), num_float16=sum(v.dtype == torch.float16 for v in given.values()),
                          num_text=len(text_keys), extras=extras)
    return model, weights


@torch.no_grad()
def clip_table_from_state(clip_state: dict[str, torch.Tensor], names: list[str], source: str) -> tuple[TextTable, ClipWeights]:
    """The (T, 512) table of L2-normalised text embeddings of `names`, from the checkpoint's CLIP.

    Runs in float32 on the CPU from the stored (float16) weights. The official code ran
    clip.encode_text in float16 on its GPU, so its rows differ from these by float16
    rounding (about 2e-4 per entry with random ViT-B/32 weights; cosine > 0.99999).
    """
    import open_clip

    model, weights = check_clip_state(clip_state, source)
    text = {k: clip_state[k].float() for k in clip_text_keys(model)}
    model.load_state_dict(text, strict=False, assign=True)  # the image tower stays on the meta device, unused
    still_meta = [n for n, p in model.named_parameters() if p.is_meta and not n.startswith("visual.")
                  and n not in ("logit_scale", "logit_bias")]
    if still_meta:
        raise OfficialImportError(f"{source}: open_clip's {CLIP_ARCH} text tower needs {still_meta[:3]}, which "
                                  f"clip_model.* does not give")
    tokenizer = open_clip.get_tokenizer(CLIP_ARCH)
    # CLIP's text transformer is causal and pools at the end-of-text token (the largest id), so
    # positions after the longest prompt's end never reach the result: run on that prefix only
    # (exact, and an order of magnitude less work than the full 77-token context).
    used = int(tokenizer(list(names)).argmax(dim=-1).max()) + 1
    model.positional_embedding = torch.nn.Parameter(model.positional_embedding[:used], requires_grad=False)
    # CLIP's causal mask (additive, -inf above the diagonal); a non-persistent buffer, so not in the file.
    model.attn_mask = torch.full((used, used), float("-inf")).triu_(1)
    table = clip_text_table(model, lambda texts: tokenizer(texts)[:, :used], list(names),
                            f"open_clip:{CLIP_ARCH}:{source} clip_model.*")
    return table, weights
