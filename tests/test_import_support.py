"""Support for the test_import* tests (no tests here): checkpoints in the official HTT/FHTP
layout built from small random tensors, and an independent re-statement of the official
forward, written from the layout facts of issue 8 (not from fhtp's code):

- ResNet-18 in torchvision's layout, pooled by a mean over H and W (its fc unused).
- DETR pre-norm encoder layers (nn.MultiheadAttention, dropout 0): queries and keys get the
  sinusoidal encoding pe[p, 2i] = sin(p / 10000^(2i/d)), pe[p, 2i+1] = cos(...), values not;
  a final LayerNorm. The action token sits at position 0 of the global sequence.
- In each k-frame segment the first frame is always unmasked; padding masks later frames.
- Pose MLP: Linear, LeakyReLU(0.01), Linear, LeakyReLU(0.01), Linear -> J*3 raw (u, v, s);
  2D = 100 (u, v) + image centre; z = fx * 1e-4 * s + 0.4; X, Y = (xy - c) z / fx.
- Object: classifier(image_to_olabel_embed(F_H)), no activation between.
- Hand type (FHTP): classifier on the ResNet feature; the text feature is the L2-normalised
  CLIP embedding of the argmax type.
- Token: concat_to_action_input [F_H, pose(raw u, v), object softmax]; models/htt.py adds
  hlabel_concat_to_action_input [that, text] when train=True; htt_fpha has one layer over
  [F_H, pose, object, text].
"""
from __future__ import annotations

import collections
import math

import torch
import torch.nn.functional as F

D_MODEL = 512  # fixed by the layout: the ResNet-18 feature enters the transformer unprojected
NUM_HEADS = 8
OFFICIAL_HAND_TYPES = [
    "No hand", "large diameter", "medium wrap", "adducted thumb", "prismatic finger", "pinch", "precision disc",
    "tripod", "fixed hook", "index finger", "extension type", "writing tripod", "parallel extension",
    "abduction grip", "lateral tripod", "quadpod", "stick", "pincer", "flattened palm", "thumb in",
    "curl index finger", "spray", "fist", "bend index finger"]


# ----------------------------------------------------------------------------- building
class _Rand:
    def __init__(self, seed: int):
        self.g = torch.Generator().manual_seed(seed)

    def normal(self, *shape, std=1.0, mean=0.0, dtype=torch.float32):
        return (torch.randn(*shape, generator=self.g) * std + mean).to(dtype)

    def linear(self, prefix: str, n_in: int, n_out: int, out: dict, bias_std=0.05):
        out[prefix + "weight"] = self.normal(n_out, n_in, std=1.0 / math.sqrt(n_in))
        out[prefix + "bias"] = self.normal(n_out, std=bias_std)

    def layer_norm(self, prefix: str, n: int, out: dict):
        out[prefix + "weight"] = self.normal(n, std=0.1, mean=1.0)
        out[prefix + "bias"] = self.normal(n, std=0.1)


def resnet18_keys(r: _Rand, prefix: str, out: dict) -> None:
    """torchvision's ResNet-18 state-dict layout (BasicBlock x [2, 2, 2, 2]) with its 1000-way fc."""
    def bn(p, c):
        out[p + "weight"] = r.normal(c, std=0.1, mean=1.0)
        out[p + "bias"] = r.normal(c, std=0.1)
        out[p + "running_mean"] = r.normal(c, std=0.1)
        out[p + "running_var"] = torch.rand(c, generator=r.g) + 0.5
        out[p + "num_batches_tracked"] = torch.tensor(1234, dtype=torch.long)

    def conv(p, c_out, c_in, k):
        out[p] = r.normal(c_out, c_in, k, k, std=math.sqrt(2.0 / (c_in * k * k)))

    conv(prefix + "conv1.weight", 64, 3, 7)
    bn(prefix + "bn1.", 64)
    c_in = 64
    for i, planes in enumerate((64, 128, 256, 512), start=1):
        for b in range(2):
            p = f"{prefix}layer{i}.{b}."
            conv(p + "conv1.weight", planes, c_in if b == 0 else planes, 3)
            bn(p + "bn1.", planes)
            conv(p + "conv2.weight", planes, planes, 3)
            bn(p + "bn2.", planes)
            if b == 0 and i > 1:
                conv(p + "downsample.0.weight", planes, c_in, 1)
                bn(p + "downsample.1.", planes)
        c_in = planes
    r.linear(prefix + "fc.", 512, 1000, out)


def positional_table(length: int, d: int) -> torch.Tensor:
    """(1, length, d) from the formula: even columns sin(p / 10000^(2i/d)), odd columns cos."""
    pe = torch.zeros(length, d, dtype=torch.float64)
    p = torch.arange(length, dtype=torch.float64)[:, None]
    i = torch.arange(0, d, 2, dtype=torch.float64)[None, :]
    pe[:, 0::2] = torch.sin(p / 10000.0 ** (i / d))
    pe[:, 1::2] = torch.cos(p / 10000.0 ** (i / d))
    return pe.float()[None]


def encoder_keys(r: _Rand, prefix: str, layers: int, ff: int, out: dict) -> None:
    d = D_MODEL
    for i in range(layers):
        p = f"{prefix}layers.{i}."
        out[p + "self_attn.in_proj_weight"] = r.normal(3 * d, d, std=1.0 / math.sqrt(d))
        out[p + "self_attn.in_proj_bias"] = r.normal(3 * d, std=0.05)
        r.linear(p + "self_attn.out_proj.", d, d, out)
        r.linear(p + "linear1.", d, ff, out)
        r.linear(p + "linear2.", ff, d, out)
        r.layer_norm(p + "norm1.", d, out)
        r.layer_norm(p + "norm2.", d, out)
    r.layer_norm(prefix + "norm.", d, out)


def official_state(kind: str = "htt", hands: int = 1, objects: int = 5, actions: int = 6, hand_types: int = 24,
                   ff: int = 32, layers: tuple[int, int] = (2, 2), seed: int = 0, clip: dict | None = None,
                   pe_rows: int = 5000) -> collections.OrderedDict:
    """A state_dict in the official layout. kind: htt | fhtp (models/htt.py) | fhtp-fpha (models/htt_fpha.py).
    clip: the clip_model.* tensors (without the prefix) for the FHTP kinds."""
    r, d, J = _Rand(seed), D_MODEL, 21 * hands
    s: dict = collections.OrderedDict()
    resnet18_keys(r, "meshregnet.base_net.", s)
    s["transformer_pe.pe"] = positional_table(pe_rows, d)
    encoder_keys(r, "transformer_pose.encoder.", layers[0], ff, s)
    for i, (n_in, n_out) in enumerate(((d, d), (d, d), (d, J * 3))):
        r.linear(f"image_to_hand_pose.mlp.{2 * i}.", n_in, n_out, s)
    r.linear("image_to_olabel_embed.", d, d, s)
    r.linear("obj_classification.classifier.", d, objects, s)
    r.linear("hand_pose3d_to_action_input.", J * 2, d, s)
    r.linear("olabel_to_action_input.", objects, d, s)
    r.linear("concat_to_action_input.", (4 if kind == "fhtp-fpha" else 3) * d, d, s)
    s["action_token"] = r.normal(1, 1, d)
    encoder_keys(r, "transformer_action.encoder.", layers[1], ff, s)
    r.linear("action_classification.classifier.", d, actions, s)
    if kind != "htt":
        r.linear("hand_type_classification.classifier.", d, hand_types, s)
        if kind == "fhtp":
            r.linear("hlabel_concat_to_action_input.", 2 * d, d, s)
        for k, v in (clip or {}).items():
            s["clip_model." + k] = v
    return s


def openai_clip_vit_b32_state(seed: int = 0) -> dict[str, torch.Tensor]:
    """A random CLIP ViT-B/32 in OpenAI's layout and dtypes as clip.load leaves them on a GPU:
    Linear/conv weights and biases, attention projections, text_projection and visual.proj in
    float16; embeddings, LayerNorms and logit_scale in float32."""
    r = _Rand(seed)
    s: dict[str, torch.Tensor] = {}
    half = torch.float16

    def blocks(prefix: str, width: int, n: int):
        for i in range(n):
            p = f"{prefix}resblocks.{i}."
            s[p + "ln_1.weight"] = r.normal(width, std=0.05, mean=1.0)
            s[p + "ln_1.bias"] = r.normal(width, std=0.05)
            s[p + "attn.in_proj_weight"] = r.normal(3 * width, width, std=0.02, dtype=half)
            s[p + "attn.in_proj_bias"] = r.normal(3 * width, std=0.02, dtype=half)
            s[p + "attn.out_proj.weight"] = r.normal(width, width, std=0.02, dtype=half)
            s[p + "attn.out_proj.bias"] = r.normal(width, std=0.02, dtype=half)
            s[p + "ln_2.weight"] = r.normal(width, std=0.05, mean=1.0)
            s[p + "ln_2.bias"] = r.normal(width, std=0.05)
            s[p + "mlp.c_fc.weight"] = r.normal(4 * width, width, std=0.02, dtype=half)
            s[p + "mlp.c_fc.bias"] = r.normal(4 * width, std=0.02, dtype=half)
            s[p + "mlp.c_proj.weight"] = r.normal(width, 4 * width, std=0.02, dtype=half)
            s[p + "mlp.c_proj.bias"] = r.normal(width, std=0.02, dtype=half)

    s["positional_embedding"] = r.normal(77, 512, std=0.01)
    s["text_projection"] = r.normal(512, 512, std=512 ** -0.5, dtype=half)
    s["logit_scale"] = torch.tensor(math.log(1 / 0.07))
    s["visual.class_embedding"] = r.normal(768, std=768 ** -0.5)
    s["visual.positional_embedding"] = r.normal(50, 768, std=768 ** -0.5)
    s["visual.proj"] = r.normal(768, 512, std=768 ** -0.5, dtype=half)
    s["visual.conv1.weight"] = r.normal(768, 3, 32, 32, std=0.02, dtype=half)
    for ln in ("visual.ln_pre.", "visual.ln_post."):
        s[ln + "weight"] = r.normal(768, std=0.05, mean=1.0)
        s[ln + "bias"] = r.normal(768, std=0.05)
    blocks("visual.transformer.", 768, 12)
    blocks("transformer.", 512, 12)
    s["token_embedding.weight"] = r.normal(49408, 512, std=0.02)
    s["ln_final.weight"] = r.normal(512, std=0.05, mean=1.0)
    s["ln_final.bias"] = r.normal(512, std=0.05)
    return s


def with_module_prefix(state: dict) -> collections.OrderedDict:
    return collections.OrderedDict(("module." + k, v) for k, v in state.items())


def save_official_checkpoint(path, state: dict, epoch: int = 45) -> None:
    """The official training script's torch.save dict: epoch, network, state_dict, the optimizer's
    state_dict and the scheduler as a pickled StepLR carrying the whole Adam (state a defaultdict).
    Adam runs over a few parameters only, to keep the file small."""
    params = [torch.nn.Parameter(state[k].detach().clone().float())
              for k in [k for k in state if k.endswith("action_classification.classifier.weight")
                        or k.endswith("action_token")]]
    optimizer = torch.optim.Adam(params, lr=3e-5)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, 15, gamma=0.5)
    sum(p.square().sum() for p in params).backward()
    optimizer.step()
    scheduler.step()
    assert isinstance(optimizer.state, collections.defaultdict)
    torch.save({"epoch": epoch, "network": "HTT", "state_dict": state, "optimizer": optimizer.state_dict(),
                "scheduler": scheduler}, str(path))


# ----------------------------------------------------------------------------- the official forward
def _bn(x, s, p):
    return F.batch_norm(x, s[p + "running_mean"], s[p + "running_var"], s[p + "weight"], s[p + "bias"],
                        training=False, eps=1e-5)


def resnet18_features(s, p: str, images: torch.Tensor) -> torch.Tensor:
    """(N, 3, H, W) -> (N, 512): conv1/bn/relu/maxpool, 4 stages of 2 BasicBlocks, mean over H, W."""
    x = F.relu(_bn(F.conv2d(images, s[p + "conv1.weight"], stride=2, padding=3), s, p + "bn1."))
    x = F.max_pool2d(x, 3, stride=2, padding=1)
    for i in range(1, 5):
        for b in range(2):
            q = f"{p}layer{i}.{b}."
            stride = 2 if (b == 0 and i > 1) else 1
            y = F.relu(_bn(F.conv2d(x, s[q + "conv1.weight"], stride=stride, padding=1), s, q + "bn1."))
            y = _bn(F.conv2d(y, s[q + "conv2.weight"], padding=1), s, q + "bn2.")
            if q + "downsample.0.weight" in s:
                x = _bn(F.conv2d(x, s[q + "downsample.0.weight"], stride=stride), s, q + "downsample.1.")
            x = F.relu(y + x)
    return x.mean(3).mean(2)


def official_encoder(s, p: str, src: torch.Tensor, pos: torch.Tensor, key_padding_mask: torch.Tensor,
                     heads: int = NUM_HEADS) -> torch.Tensor:
    """DETR pre-norm encoder over (B, L, D) with (B, L, D) positions; nn.MultiheadAttention's maths."""
    x = src.transpose(0, 1)  # (L, B, D): the official module permutes to sequence-first
    pos = pos.transpose(0, 1)
    d = x.shape[-1]
    n = 1 + max(int(k[len(p + "layers."):].split(".")[0]) for k in s if k.startswith(p + "layers."))
    for i in range(n):
        q = f"{p}layers.{i}."
        y = F.layer_norm(x, (d,), s[q + "norm1.weight"], s[q + "norm1.bias"])
        attn, _ = F.multi_head_attention_forward(
            y + pos, y + pos, y, d, heads, s[q + "self_attn.in_proj_weight"], s[q + "self_attn.in_proj_bias"],
            None, None, False, 0.0, s[q + "self_attn.out_proj.weight"], s[q + "self_attn.out_proj.bias"],
            training=False, key_padding_mask=key_padding_mask, need_weights=False)
        x = x + attn
        y = F.layer_norm(x, (d,), s[q + "norm2.weight"], s[q + "norm2.bias"])
        x = x + F.linear(F.relu(F.linear(y, s[q + "linear1.weight"], s[q + "linear1.bias"])),
                         s[q + "linear2.weight"], s[q + "linear2.bias"])
    x = F.layer_norm(x, (d,), s[p + "norm.weight"], s[p + "norm.bias"])
    return x.transpose(0, 1)


def _lin(s, p, x):
    return F.linear(x, s[p + "weight"], s[p + "bias"])


def official_forward(state: dict, kind: str, images: torch.Tensor, not_padding: torch.Tensor, camintr: torch.Tensor,
                     k: int, K: int, train: bool = True, text_features: torch.Tensor | None = None) -> dict:
    """The official forward (kind: htt | fhtp | fhtp-fpha) on flattened frames, as the layout facts describe it.

    images (N, 3, H, W) already normalised (x/255 - 0.5); not_padding (N,) float; camintr
    (N, 3, 3); N = B*K. text_features (T', 512): the CLIP text features of the label names
    (unnormalised). Returns per-frame joints2d (N, J, 2), depth (N, J), joints3d, object
    logits, hand-type logits (FHTP), and action logits (B, A).
    """
    s = {k_.removeprefix("module."): v.double() if v.is_floating_point() else v for k_, v in state.items()}
    N, _, H, W = images.shape
    features = resnet18_features(s, "meshregnet.base_net.", images)  # (N, 512)
    d = features.shape[-1]
    pe = s["transformer_pe.pe"]

    seg = features.view(-1, k, d)
    weights = not_padding.double().view(-1, k).clone()
    weights[:, 0] = 1.0
    f_h = official_encoder(s, "transformer_pose.encoder.", seg, pe[:, :k].repeat(seg.shape[0], 1, 1),
                           (1 - weights).bool()).flatten(0, 1)  # (N, d)

    h = F.leaky_relu(_lin(s, "image_to_hand_pose.mlp.0.", f_h), 0.01)
    h = F.leaky_relu(_lin(s, "image_to_hand_pose.mlp.2.", h), 0.01)
    raw = _lin(s, "image_to_hand_pose.mlp.4.", h).view(N, -1, 3)
    focal = camintr[:, :1, :1].double()  # (N, 1, 1)
    z = focal * (raw[:, :, 2:3] * 1e-4) + 0.4
    xy = raw[:, :, :2] * 100 + torch.tensor([W / 2, H / 2], dtype=torch.float64)
    XY = (xy - camintr[:, None, :2, 2].double()) * z / focal
    out = {"joints2d": xy, "depth": z[..., 0], "joints3d": torch.cat([XY, z], dim=-1)}

    obj_logits = _lin(s, "obj_classification.classifier.", _lin(s, "image_to_olabel_embed.", f_h))
    out["object_logits"] = obj_logits
    cues = [f_h, _lin(s, "hand_pose3d_to_action_input.", raw[:, :, :2].flatten(1, 2)),
            _lin(s, "olabel_to_action_input.", obj_logits.softmax(dim=1))]
    if kind != "htt":
        ht = _lin(s, "hand_type_classification.classifier.", features)  # on the ResNet feature, not F_H
        out["hand_type_logits"] = ht
        text = F.normalize(text_features.double()[ht.argmax(dim=1)], dim=1)
    if kind == "htt":
        token = _lin(s, "concat_to_action_input.", torch.cat(cues, dim=1))
    elif kind == "fhtp-fpha":
        token = _lin(s, "concat_to_action_input.", torch.cat(cues + [text], dim=1))
    else:  # models/htt.py
        token = _lin(s, "concat_to_action_input.", torch.cat(cues, dim=1))
        if train:
            token = _lin(s, "hlabel_concat_to_action_input.", torch.cat([token, text], dim=1))

    seq = token.view(-1, K, d)
    seq = torch.cat([s["action_token"].expand(seq.shape[0], -1, -1), seq], dim=1)
    mask = torch.cat([torch.zeros(seq.shape[0], 1, dtype=torch.bool),
                      (1 - not_padding.double().view(-1, K)).bool()], dim=1)
    a = official_encoder(s, "transformer_action.encoder.", seq, pe[:, :K + 1].repeat(seq.shape[0], 1, 1), mask)
    out["action_logits"] = _lin(s, "action_classification.classifier.", a[:, 0])
    return out


def openai_clip_encode_text(clip: dict[str, torch.Tensor], tokens: torch.Tensor) -> torch.Tensor:
    """OpenAI CLIP's encode_text, float32: token + positional embedding, 12 pre-LN residual blocks
    (causal attention, MLP with QuickGELU x * sigmoid(1.702 x)), ln_final, the row of the
    end-of-text token (the largest token id) times text_projection."""
    s = {k: v.float() for k, v in clip.items() if not k.startswith("visual.")}
    x = s["token_embedding.weight"][tokens] + s["positional_embedding"]  # (B, L, 512)
    L, d = x.shape[1], x.shape[2]
    causal = torch.full((L, L), float("-inf")).triu_(1)
    x = x.transpose(0, 1)
    for i in range(12):
        p = f"transformer.resblocks.{i}."
        y = F.layer_norm(x, (d,), s[p + "ln_1.weight"], s[p + "ln_1.bias"])
        attn, _ = F.multi_head_attention_forward(
            y, y, y, d, 8, s[p + "attn.in_proj_weight"], s[p + "attn.in_proj_bias"], None, None, False, 0.0,
            s[p + "attn.out_proj.weight"], s[p + "attn.out_proj.bias"], training=False, need_weights=False,
            attn_mask=causal)
        x = x + attn
        y = F.layer_norm(x, (d,), s[p + "ln_2.weight"], s[p + "ln_2.bias"])
        y = F.linear(y, s[p + "mlp.c_fc.weight"], s[p + "mlp.c_fc.bias"])
        x = x + F.linear(y * torch.sigmoid(1.702 * y), s[p + "mlp.c_proj.weight"], s[p + "mlp.c_proj.bias"])
    x = F.layer_norm(x.transpose(0, 1), (d,), s["ln_final.weight"], s["ln_final.bias"])
    return x[torch.arange(x.shape[0]), tokens.argmax(dim=-1)] @ s["text_projection"]


# ----------------------------------------------------------------------------- comparing
# Import with a small input and short clips (settings the weights do not fix) so float64
# forwards take a second.
SMALL = ["input_width=64", "input_height=48", "segment_length=4", "clip_length=8"]
ACTIONS = [f"action {i}" for i in range(6)]
OBJECTS = [f"object {i}" for i in range(5)]


def official_inputs(seed: int = 1, K: int = 8, H: int = 48, W: int = 64):
    """One clip: frames (1, K, H, W, 3) uint8, valid (1, K) with the last five frames padding (so
    the second 4-frame segment is all padding: its first frame stays unmasked locally), intrinsics.

    Pixel values are those for which x * (1/255) (fhtp's encoder) and x / 255 (torchvision's
    to_tensor, the official pipeline) round to the same float32, so the comparison measures the
    mapping, not that 1-ULP preprocessing difference. Each frame has its own colour (per channel)
    plus noise, so the frames get different features (and hand types)."""
    g = torch.Generator().manual_seed(seed)
    x = torch.arange(256, dtype=torch.uint8)
    agree = x[x.float() * (1.0 / 255.0) == x.float().div(255)]
    frames = []
    for _ in range(K):
        colour = torch.randint(0, len(agree) - 12, (3,), generator=g)
        frames.append(agree[colour + torch.randint(0, 12, (H, W, 3), generator=g)])
    frames = torch.stack(frames)[None]
    valid = torch.tensor([[True, True, True] + [False] * (K - 3)])
    intrinsics = torch.tensor([[[58.0, 0.0, 30.5], [0.0, 59.0, 25.0], [0.0, 0.0, 1.0]]], dtype=torch.float64)
    return frames, valid, intrinsics


def max_differences(model, state: dict, kind: str, train: bool = True, text_features=None, seed: int = 1) -> dict:
    """Run the imported fhtp model (float64) and the official re-statement on the same clip;
    the largest absolute difference per output."""
    model = model.double().eval()
    for name in ("input_mean", "input_std"):  # a 0-d buffer would not promote the float32 pixels to float64
        buffer = getattr(model, name)
        if buffer.dim() == 0:
            setattr(model, name, buffer.reshape(1))
    cfg = model.cfg
    frames, valid, intrinsics = official_inputs(seed, cfg.clip_length, cfg.input_height, cfg.input_width)
    K = cfg.clip_length
    with torch.no_grad():
        ours = model(frames, valid, intrinsics)
        images = frames.flatten(0, 1).permute(0, 3, 1, 2).float().div(255).double() - 0.5
        ref = official_forward(state, kind, images, valid.flatten().double(), intrinsics.repeat_interleave(K, 0),
                               cfg.segment_length, K, train=train, text_features=text_features)
    pairs = {"joints2d": "joints2d", "depth_m": "depth", "joints3d": "joints3d", "object_logits": "object_logits",
             "action_logits": "action_logits"}
    if "hand_type_logits" in ref:
        pairs["hand_type_logits"] = "hand_type_logits"
    diffs = {a: (ours[a].reshape(ref[b].shape) - ref[b]).abs().max().item() for a, b in pairs.items()}
    if "hand_type_logits" in ref:
        diffs["distinct_hand_types"] = len(set(ref["hand_type_logits"].argmax(dim=1).tolist()))
    return diffs


def with_varied_hand_types(state: dict, seed: int = 1) -> dict:
    """Centre the hand-type head on the mean ResNet feature of the test clip (bias = -W f_mean),
    so its argmax follows what differs between frames and the clip exercises several rows of
    the text table (random weights otherwise predict one type everywhere)."""
    key = next(k for k in state if k.endswith("hand_type_classification.classifier.weight"))
    s = {k.removeprefix("module."): v.double() if v.is_floating_point() else v for k, v in state.items()}
    frames, _, _ = official_inputs(seed)
    images = frames.flatten(0, 1).permute(0, 3, 1, 2).float().div(255).double() - 0.5
    with torch.no_grad():
        mean = resnet18_features(s, "meshregnet.base_net.", images).mean(dim=0)
    out = dict(state)
    out[key.replace(".weight", ".bias")] = -(state[key].double() @ mean).float()
    return out
