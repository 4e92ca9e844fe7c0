"""Parity of the exported graphs with the PyTorch model in eval mode, measured and recorded.

Per graph, each ORT graph gets the PyTorch model's own inputs for that stage (encoder on
frames, local on PyTorch features, global on PyTorch tokens); end to end, the ORT chain
encoder -> local -> global runs on the frames alone and is compared with model.forward
on the same clips. Continuous outputs must satisfy |ort - torch| <= atol + rtol * |torch|;
argmax outputs (hand type, action) must agree exactly wherever the PyTorch decision is
numerically determined, i.e. its top-2 probability margin exceeds twice that tolerance
(closer than that, two float orders may legitimately pick either class; such near ties
are counted and reported, and the tokens/actions that depend on a flipped near tie are
left out of the continuous comparison).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import onnxruntime as ort
import torch

from fhtp.models.network import FHTP
from fhtp.runtime.graph_spec import LOCAL

from .inputs import ClipBatch

ENCODER_CHUNK = 8  # frames per encoder run (bounds the activation memory of a full clip)


def run_batched(session, feeds: dict[str, np.ndarray], chunk: int) -> list[np.ndarray]:
    """Run `session` over the leading axis of every feed in chunks of `chunk`, concatenating outputs."""
    total = len(next(iter(feeds.values())))
    parts = [session.run(None, {k: v[i:i + chunk] for k, v in feeds.items()}) for i in range(0, total, chunk)]
    return [np.concatenate([p[j] for p in parts]) for j in range(len(parts[0]))]


@dataclass(frozen=True)
class Tolerance:
    rtol: float = 1e-3
    atol: float = 1e-4


def compare(got: np.ndarray, want: np.ndarray, tol: Tolerance, mask: np.ndarray | None = None) -> dict:
    """Figures for one continuous output: max |diff|, and `worst` = max |diff| / (atol + rtol |want|)
    (<= 1 is within tolerance). mask (broadcastable to the leading axes) selects what counts."""
    got, want = np.asarray(got, np.float64), np.asarray(want, np.float64)
    diff = np.abs(got - want)
    ratio = diff / (tol.atol + tol.rtol * np.abs(want))
    if mask is not None:
        mask = np.broadcast_to(mask.reshape(mask.shape + (1,) * (diff.ndim - mask.ndim)), diff.shape)
        diff, ratio = diff[mask], ratio[mask]
    if diff.size == 0:
        return {"max_abs_diff": 0.0, "worst": 0.0, "compared": 0, "ok": True}
    worst = float(ratio.max())
    return {"max_abs_diff": float(diff.max()), "worst": worst, "compared": int(diff.size), "ok": bool(worst <= 1.0)}


def compare_argmax(got_prob: np.ndarray, want_prob: np.ndarray, tol: Tolerance) -> tuple[dict, np.ndarray]:
    """Agreement of the argmax over the last axis. Returns the figures and a bool array (leading
    axes) that is True where the argmaxes differ (decisive or not)."""
    got_arg, want_arg = got_prob.argmax(-1), want_prob.argmax(-1)
    top2 = np.sort(want_prob, axis=-1)[..., -2:]
    decisive = (top2[..., 1] - top2[..., 0]) > 2 * (tol.atol + tol.rtol * top2[..., 1])
    flipped = got_arg != want_arg
    figures = {"total": int(flipped.size), "agree": int((~flipped).sum()), "near_ties": int((~decisive).sum()),
               "decisive_disagreements": int((flipped & decisive).sum()),
               "near_tie_flips": int((flipped & ~decisive).sum())}
    figures["ok"] = figures["decisive_disagreements"] == 0
    return figures, flipped


@torch.no_grad()
def torch_reference(model: FHTP, clips: ClipBatch) -> dict[str, np.ndarray]:
    """model.forward clip by clip (bounded memory), as numpy, with softmax probabilities."""
    model.eval()
    outs = []
    for b in range(len(clips)):
        out = model(torch.from_numpy(clips.frames[b:b + 1]), torch.from_numpy(clips.valid[b:b + 1]),
                    torch.from_numpy(clips.intrinsics[b:b + 1]))
        result = {"feature": out["features"], "joints2d": out["joints2d"], "joints3d": out["joints3d"],
                  "object_prob": out["object_logits"].softmax(-1), "token": out["token"],
                  "action_prob": out["action_logits"].softmax(-1)}
        if "hand_type_logits" in out:
            result["hand_type_prob"] = out["hand_type_logits"].softmax(-1)
        outs.append({k: v.numpy() for k, v in result.items()})
    return {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}


class GraphChain:
    """The three ORT sessions run the way the runtime runs them, on whole clips."""

    def __init__(self, encoder: ort.InferenceSession, local: ort.InferenceSession, global_: ort.InferenceSession,
                 segment_length: int, has_hand_type: bool):
        self.encoder, self.local, self.global_ = encoder, local, global_
        self.k = segment_length
        self.local_outputs = LOCAL.output_names(has_hand_type)

    def encode(self, frames: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
        """frames (B, K, H, W, 3) -> features (B, K, C). Given valid (B, K), only real frames are
        encoded and padding gets zero features (nothing real depends on them: padded keys are
        masked, and a segment's always-attended first frame is real whenever the segment is)."""
        B, K = frames.shape[:2]
        flat = frames.reshape(B * K, *frames.shape[2:])
        if valid is None:
            (feature,) = run_batched(self.encoder, {"image": flat}, ENCODER_CHUNK)
            return feature.reshape(B, K, -1)
        keep = valid.reshape(-1)
        (real,) = run_batched(self.encoder, {"image": flat[keep]}, ENCODER_CHUNK)
        feature = np.zeros((B * K, real.shape[-1]), np.float32)
        feature[keep] = real
        return feature.reshape(B, K, -1)

    def local_step(self, features: np.ndarray, valid: np.ndarray, intrinsics: np.ndarray) -> dict[str, np.ndarray]:
        """features (B, K, C), valid (B, K), intrinsics (B, 3, 3) -> local outputs (B, K, ...), segment by segment."""
        B, K = valid.shape
        S = K // self.k
        feeds = {"feature": np.ascontiguousarray(features.reshape(B * S, self.k, -1), dtype=np.float32),
                 "valid": np.ascontiguousarray(valid.reshape(B * S, self.k)),
                 "intrinsics": np.repeat(intrinsics, S, axis=0).astype(np.float32)}
        outs = self.local.run(None, feeds)
        return {name: out.reshape(B, K, *out.shape[2:]) for name, out in zip(self.local_outputs, outs)}

    def global_step(self, tokens: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """One clip at a time (batch 1, as streaming runs it) -> action_prob (B, A)."""
        return np.concatenate([self.global_.run(None, {"token": tokens[b:b + 1].astype(np.float32),
                                                       "valid": valid[b:b + 1]})[0] for b in range(len(tokens))])

    def __call__(self, clips: ClipBatch) -> dict[str, np.ndarray]:
        out = {"feature": self.encode(clips.frames)}
        out.update(self.local_step(out["feature"], clips.valid, clips.intrinsics))
        out["action_prob"] = self.global_step(out["token"], clips.valid)
        return out


def measure_parity(model: FHTP, chain: GraphChain, clips: ClipBatch, tol: Tolerance = Tolerance()) -> dict:
    """Per-graph and end-to-end parity figures on `clips`; "passed" says whether all are in bounds."""
    ref = torch_reference(model, clips)
    valid, intrinsics = clips.valid, clips.intrinsics
    has_type = "hand_type_prob" in ref
    report: dict = {"tolerance": {"rtol": tol.rtol, "atol": tol.atol}, "inputs": {
        "source": clips.source, "clips": len(clips), "valid_lengths": [int(v.sum()) for v in valid],
        "frames": int(valid.size), "segments": int(valid.size // chain.k)}}

    # Per graph: each ORT graph on PyTorch's inputs for that stage.
    encoder_feature = chain.encode(clips.frames)
    report["encoder"] = {"feature": compare(encoder_feature, ref["feature"], tol)}
    local = chain.local_step(ref["feature"], valid, intrinsics)
    report["local"], _ = _local_figures(local, ref, tol, has_type)
    action = chain.global_step(ref["token"], valid)
    report["global"] = _action_figures(action, ref, tol, np.zeros(len(clips), bool))

    # End to end: the ORT chain on frames alone.
    e2e_local = chain.local_step(encoder_feature, valid, intrinsics)
    e2e, flipped = _local_figures(e2e_local, ref, tol, has_type)
    e2e["feature"] = report["encoder"]["feature"]
    # A clip whose real frames hold a flipped near tie gets other tokens: its action is left out.
    flipped_clips = (flipped & valid).any(axis=1)
    e2e_action = chain.global_step(e2e_local["token"], valid)
    e2e.update(_action_figures(e2e_action, ref, tol, flipped_clips))
    report["end_to_end"] = e2e
    report["passed"] = all(_all_ok(report[g]) for g in ("encoder", "local", "global", "end_to_end"))
    return report


def _local_figures(got: dict, ref: dict, tol: Tolerance, has_type: bool) -> tuple[dict, np.ndarray]:
    """Figures for the local outputs, and (B, K) bool: frames whose hand-type argmax flipped."""
    figures = {name: compare(got[name], ref[name], tol) for name in ("joints2d", "joints3d", "object_prob")}
    diff_m = np.linalg.norm(got["joints3d"].astype(np.float64) - ref["joints3d"], axis=-1)
    figures["joints3d"]["max_diff_mm"] = float(diff_m.max() * 1000.0)
    figures["joints2d"]["max_diff_px"] = float(np.linalg.norm(got["joints2d"] - ref["joints2d"], axis=-1).max())
    flipped = np.zeros(ref["token"].shape[:2], bool)
    if has_type:
        figures["hand_type_prob"] = compare(got["hand_type_prob"], ref["hand_type_prob"], tol)
        figures["hand_type_argmax"], flips = compare_argmax(got["hand_type_prob"], ref["hand_type_prob"], tol)
        flipped = flips.any(axis=-1)  # (B, K): any typed hand flipped in that frame
    # A flipped near tie reads another row of the text table: that frame's token differs by design.
    figures["token"] = compare(got["token"], ref["token"], tol, mask=~flipped)
    return figures, flipped


def _action_figures(got: np.ndarray, ref: dict, tol: Tolerance, excluded: np.ndarray) -> dict:
    argmax, flips = compare_argmax(got[~excluded], ref["action_prob"][~excluded], tol)
    argmax["excluded_clips"] = int(excluded.sum())
    return {"action_prob": compare(got, ref["action_prob"], tol, mask=~excluded), "action_argmax": argmax}


def _all_ok(figures: dict) -> bool:
    return all(v.get("ok", True) for v in figures.values() if isinstance(v, dict))


def parity_failures(report: dict) -> list[str]:
    """One short phrase per out-of-bounds figure, e.g. 'local joints3d max |diff| 3.2e-03 (worst 4.1x tolerance)'."""
    failures = []
    for graph in ("encoder", "local", "global", "end_to_end"):
        for name, fig in report.get(graph, {}).items():
            if isinstance(fig, dict) and not fig.get("ok", True):
                if "worst" in fig:
                    failures.append(f"{graph} {name} max |diff| {fig['max_abs_diff']:.2e} ({fig['worst']:.1f}x tolerance)")
                else:
                    failures.append(f"{graph} {name}: {fig['decisive_disagreements']} of {fig['total']} disagree")
    return failures
