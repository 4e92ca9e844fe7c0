"""One stream through a loaded engine, without threads: frames in, results out.

    stream = engine.open_stream(intrinsics_input)     # (3, 3) at the input size
    for i, image in enumerate(frames):                 # uint8 (H, W, 3), the model's colours
        for result in stream.push(image, frame_index=i):
            ...                                        # FrameResult | ActionResult
    results = stream.finish()                          # the last partial segment

Every sampled frame is encoded (in micro-batches when asked), then handed with its
FrameMeta to the poser of the pose mode:
  * SegmentPoser: the local graph on every k sampled frames (a segment), their poses
    together;
  * SlidingPoser: the local graph on every frame over the last k (pose latency of one
    frame), whose tokens enter the ring only when the window is an aligned segment.
Both push each segment's k tokens (padding included, so the ring stays segment-aligned
as an offline clip is) into a ring of the last K tokens, and the global graph runs after
every segment with `valid` marking the filled positions. At the end of a stream the
partial segment is run with `valid` marking its real frames. The README's "Streaming"
section describes the same from the user's side.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from .geometry import FrameGeometry
from .results import ActionResult, FrameResult, HandResult, Prediction, Result, top_predictions
from .smoothing import ActionSmoother
from .stats import LatencyStats
from .window import SlidingWindow

if TYPE_CHECKING:
    from .engine import Engine


class FrameMeta(NamedTuple):
    """What a sampled frame carries besides its pixels."""

    frame_index: int  # in the source, counting skipped frames
    timestamp_s: float  # seconds into the source
    t_in: float  # time.perf_counter() when it arrived (frame-in for latencies)
    geometry: FrameGeometry  # maps its input pixels back to source pixels


@dataclass
class StageStats:
    """Per-stage latency (ms) of one stream. encoder/local/global: one graph call;
    frame_to_pose: frame-in -> its FrameResult; frame_to_action: newest frame-in ->
    ActionResult; decode: grab + decode + preprocess of a sampled frame and the grabs of the
    frames skipped before it (reader thread)."""

    encoder: LatencyStats = field(default_factory=LatencyStats)
    local: LatencyStats = field(default_factory=LatencyStats)
    global_: LatencyStats = field(default_factory=LatencyStats)
    frame_to_pose: LatencyStats = field(default_factory=LatencyStats)
    frame_to_action: LatencyStats = field(default_factory=LatencyStats)
    decode: LatencyStats = field(default_factory=LatencyStats)

    def to_dict(self) -> dict:
        return {"decode": self.decode.summary(), "encoder": self.encoder.summary(), "local": self.local.summary(),
                "global": self.global_.summary(), "frame_to_pose": self.frame_to_pose.summary(),
                "frame_to_action": self.frame_to_action.summary()}


class SegmentPoser:
    """Segment mode: features collect in a k-frame buffer; a full buffer (or, at the end, a
    partial one with padding) runs the local graph once for all its frames."""

    def __init__(self, stream: "Stream"):
        e = stream.engine
        self.stream, self.k = stream, e.k
        self.features = np.zeros((1, e.k, e.C), np.float32)  # (1, k, C)
        self.valid = np.zeros((1, e.k), bool)
        self.frame_index = np.full(e.k, -1, np.int64)
        self.metas: list[FrameMeta | None] = [None] * e.k
        self.filled = 0

    def put(self, feature: np.ndarray, meta: FrameMeta) -> None:
        i = self.filled
        self.features[0, i] = feature
        self.frame_index[i] = meta.frame_index
        self.metas[i] = meta
        self.filled += 1

    def add(self, feature: np.ndarray, meta: FrameMeta) -> list[Result]:
        self.put(feature, meta)
        return self.step(emit_frames=True) if self.filled == self.k else []

    def finish(self) -> list[Result]:
        return self.step(emit_frames=True) if self.filled else []

    def step(self, emit_frames: bool) -> list[Result]:
        """The local graph on the buffer with its first `filled` frames real; their tokens
        join the ring and the global graph runs. emit_frames: a FrameResult per real frame."""
        n, s = self.filled, self.stream
        self.valid[0, :n] = True
        self.valid[0, n:] = False
        self.features[0, n:] = 0.0
        self.frame_index[n:] = -1
        out = s.run_local(self.features, self.valid)
        results: list[Result] = [s.frame_result(out, i, self.metas[i]) for i in range(n)] if emit_frames else []
        s.push_segment(out["token"][0], self.valid[0], self.frame_index, self.metas)
        self.filled = 0
        results.append(s.global_step())
        return results


class SlidingPoser:
    """Sliding mode: the local graph on every sampled frame over the last k features (the
    window carries each frame's meta); the newest frame's pose is emitted at once. When the
    window is exactly an aligned segment its tokens join the ring, as in segment mode."""

    def __init__(self, stream: "Stream"):
        e = stream.engine
        self.stream, self.k = stream, e.k
        self.window = SlidingWindow(e.k, e.C)
        self.tail = SegmentPoser(stream)  # the partial aligned segment at the end of a stream

    def add(self, feature: np.ndarray, meta: FrameMeta) -> list[Result]:
        w, s = self.window, self.stream
        w.push(feature, True, meta.frame_index, meta)
        out = s.run_local(w.rows()[None], w.valid()[None])
        results: list[Result] = [s.frame_result(out, w.newest_position(), meta)]
        if w.count % self.k == 0:
            s.push_segment(out["token"][0], w.valid(), w.frame_indices(), w.metas())
            results.append(s.global_step())
        return results

    def finish(self) -> list[Result]:
        """The frames since the last aligned segment, as one with padding at the end (their
        poses were emitted already)."""
        w = self.window
        rem = w.count % self.k
        if not rem:
            return []
        rows, metas = w.rows(), w.metas()
        for i in range(w.filled - rem, w.filled):
            self.tail.put(rows[i], metas[i])
        return self.tail.step(emit_frames=False)


POSERS = {"segment": SegmentPoser, "sliding": SlidingPoser}


class Stream:
    """Engine state for one stream: micro-batch, the pose mode's poser, token ring, smoother.
    All buffers are allocated here, once."""

    def __init__(self, engine: "Engine", intrinsics_input: np.ndarray, geometry: FrameGeometry | None):
        self.engine = e = engine
        W, H = e.input_size
        self.geometry = geometry or FrameGeometry.plan(W, H, W, H)
        self.intrinsics = np.ascontiguousarray(np.asarray(intrinsics_input, np.float32).reshape(1, 3, 3))
        self.stats = StageStats()
        self._batch = np.zeros((e.options.micro_batch, H, W, 3), np.uint8)
        self._batch_meta: list[FrameMeta] = []
        self._poser = POSERS[e.options.pose_mode](self)
        self._ring = SlidingWindow(e.K, e.D)
        self._newest: FrameMeta | None = None  # the newest real frame in the ring
        self._smoother = ActionSmoother(len(e.labels.actions), e.options.smoothing_alpha, e.options.smoothing_margin)
        self.frames_processed = 0
        self.pose_results = 0
        self.action_updates = 0

    # ------------------------------------------------------------------ input
    def push(self, image: np.ndarray, frame_index: int, timestamp_s: float = 0.0, t_in: float | None = None,
             geometry: FrameGeometry | None = None) -> list[Result]:
        """One sampled frame, uint8 (H, W, 3) or (1, H, W, 3) at the input size in the
        model's colour order. Returns the results it completes (possibly none)."""
        meta = FrameMeta(int(frame_index), float(timestamp_s), time.perf_counter() if t_in is None else t_in,
                         geometry or self.geometry)
        self._batch_meta.append(meta)
        if self._batch.shape[0] == 1:
            return self._encode(np.ascontiguousarray(image if image.ndim == 4 else image[None]))
        self._batch[len(self._batch_meta) - 1] = image.reshape(self._batch.shape[1:])
        return self._encode(self._batch) if len(self._batch_meta) == self._batch.shape[0] else []

    def flush(self) -> list[Result]:
        """Encode a partly filled micro-batch (for the end of a stream)."""
        if not self._batch_meta:
            return []
        return self._encode(self._batch[:len(self._batch_meta)])

    def finish(self) -> list[Result]:
        """End of stream: flush the micro-batch, then run a final partial segment with
        `valid` marking its real frames (its tokens join the ring; one more action update)."""
        return self.flush() + self._poser.finish()

    # ------------------------------------------------------------------ stages (shared by the posers)
    def _encode(self, batch: np.ndarray) -> list[Result]:
        n = batch.shape[0]
        t0 = time.perf_counter()
        features = self.engine.encoder.run({"image": batch}, rows=n)["feature"]
        self.stats.encoder.add((time.perf_counter() - t0) * 1e3)
        metas, self._batch_meta = self._batch_meta, []
        results: list[Result] = []
        for i in range(n):
            self.frames_processed += 1
            results += self._poser.add(features[i], metas[i])
        return results

    def run_local(self, feature: np.ndarray, valid: np.ndarray) -> dict[str, np.ndarray]:
        """The local graph on feature (1, k, C) and valid (1, k)."""
        t0 = time.perf_counter()
        out = self.engine.local.run({"feature": feature, "valid": valid, "intrinsics": self.intrinsics})
        self.stats.local.add((time.perf_counter() - t0) * 1e3)
        return out

    def push_segment(self, tokens: np.ndarray, valid: np.ndarray, frame_index: np.ndarray, metas) -> None:
        """k tokens (k, D) of one aligned segment, padding included, so the ring keeps
        segment alignment (K is a multiple of k) like an offline clip."""
        self._ring.push_many(tokens, valid, frame_index)
        self._newest = metas[int(np.flatnonzero(valid).max())]

    def global_step(self) -> ActionResult:
        e = self.engine
        t0 = time.perf_counter()
        prob = e.global_.run({"token": self._ring.rows()[None], "valid": self._ring.valid()[None]})["action_prob"][0]
        self.stats.global_.add((time.perf_counter() - t0) * 1e3)
        idx = self._ring.frame_indices()[self._ring.valid()]
        label, label_prob, changed = self._smoother.update(prob)
        names = e.labels.actions
        newest = self._newest
        latency = (time.perf_counter() - newest.t_in) * 1e3
        self.stats.frame_to_action.add(latency)
        self.action_updates += 1
        return ActionResult(frame_index=newest.frame_index, timestamp_s=newest.timestamp_s,
                            first_frame_index=int(idx.min()), window_frames=int(idx.size),
                            top5=top_predictions(prob, names, 5), label=Prediction(names[label], label_prob),
                            label_changed=changed, latency_ms=latency, action_prob=prob.copy())

    def frame_result(self, out: dict[str, np.ndarray], pos: int, meta: FrameMeta) -> FrameResult:
        """The FrameResult of position `pos` of a local-graph output."""
        e = self.engine
        joints2d = out["joints2d"][0, pos].copy()  # (J, 2) input px
        joints3d = out["joints3d"][0, pos]
        object_prob = out["object_prob"][0, pos].copy()
        ht_prob = out["hand_type_prob"][0, pos].copy() if "hand_type_prob" in out else None
        source_2d = meta.geometry.to_source(joints2d)
        per_hand = e.manifest.hands.joints_per_hand
        hands = []
        for h, name in enumerate(e.hands):
            sl = slice(h * per_hand, (h + 1) * per_hand)
            hand = HandResult(name, source_2d[sl], joints3d[sl].copy())
            if ht_prob is not None and name in e.typed_hands:
                top = top_predictions(ht_prob[e.typed_hands.index(name)], e.labels.hand_types, 3)
                hand.hand_type, hand.hand_type_top3 = top[0], top
            hands.append(hand)
        obj = int(np.argmax(object_prob))
        latency = (time.perf_counter() - meta.t_in) * 1e3
        self.stats.frame_to_pose.add(latency)
        self.pose_results += 1
        return FrameResult(frame_index=meta.frame_index, timestamp_s=meta.timestamp_s, hands=hands,
                           object=Prediction(e.labels.objects[obj], float(object_prob[obj])), latency_ms=latency,
                           joints2d_input=joints2d, object_prob=object_prob, hand_type_prob=ht_prob,
                           token=out["token"][0, pos].copy())
