"""Streaming equals offline: the engine's per-frame and per-segment outputs equal running
the three graphs on the same aligned windows, and the PyTorch model on the same clips.
A random-init tiny model (k = 4, K = 8) exported once per session."""
from __future__ import annotations

import numpy as np
import onnxruntime as ort
import pytest

from fhtp.runtime import ActionResult, Engine, EngineOptions, FrameResult
from fhtp.runtime.bundle import graph_file
from fhtp.runtime.geometry import FrameGeometry, Intrinsics
from fhtp.runtime.sources import Source, SourceInfo
from fhtp.runtime.stats import rss_mb
from runtime_support import needs_openvino, tiny_bundle, write_clip

TOL = dict(rtol=1e-5, atol=1e-5)


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    """FP32 and INT8 graphs of the same model."""
    return tiny_bundle(tmp_path_factory, int8=True)


class OfflineGraphs:
    """The three graphs run directly with onnxruntime (or OpenVINO), batch by batch, as an
    offline evaluation would: the reference the engine must match."""

    def __init__(self, folder, precision="fp32", engine="ort"):
        if engine == "ort":
            self.s = {g: ort.InferenceSession(str(folder / graph_file(g, precision)), providers=["CPUExecutionProvider"])
                      for g in ("encoder", "local", "global")}
            self.names = {g: [o.name for o in s.get_outputs()] for g, s in self.s.items()}
        else:
            from fhtp.runtime.sessions import GRAPH_PRECISION, OpenVinoSession, SessionSettings

            settings = SessionSettings(engine="openvino", compile_cache=False)
            self.s = {g: OpenVinoSession(folder / graph_file(g, GRAPH_PRECISION[precision]), settings, precision)
                      for g in ("encoder", "local", "global")}
            self.names = {g: s.output_names for g, s in self.s.items()}

    def run(self, graph, **feeds):
        return dict(zip(self.names[graph], self.s[graph].run(None, feeds)))

    def features(self, frames):
        return self.run("encoder", image=frames)["feature"]

    def segment(self, features, intrinsics, k):
        """Local graph on up to k features, padded at the end."""
        n = len(features)
        feat = np.zeros((1, k, features.shape[1]), np.float32)
        feat[0, :n] = features
        valid = np.zeros((1, k), bool)
        valid[0, :n] = True
        return self.run("local", feature=feat, valid=valid, intrinsics=intrinsics[None].astype(np.float32))

    def clip(self, tokens, valid):
        return self.run("global", token=tokens[None], valid=valid[None])["action_prob"][0]


def frames_and_intrinsics(n, engine, seed=0):
    W, H = engine.input_size
    rng = np.random.default_rng(seed)
    frames = rng.integers(0, 256, (n, H, W, 3), dtype=np.uint8)
    intrinsics = Intrinsics(0.9 * W, 0.9 * W, W / 2 + 1.5, H / 2 - 2.0, W, H).matrix()
    return frames, intrinsics


def stream_all(engine, frames, intrinsics):
    stream = engine.open_stream(intrinsics)
    results = []
    for i, f in enumerate(frames):
        results += stream.push(f, frame_index=i)
    return results + stream.finish()


def split(results):
    return ([r for r in results if isinstance(r, FrameResult)], [r for r in results if isinstance(r, ActionResult)])


def offline_reference(folder, engine, frames, intrinsics, precision="fp32", engine_name="ort"):
    """Per-frame outputs from the local graph on each aligned segment (last one padded),
    and per segment the global graph on the clip of the last K/k segments (padding at the
    end while fewer exist)."""
    k, K = engine.k, engine.K
    g = OfflineGraphs(folder, precision, engine_name)
    feats = g.features(frames)
    per_frame, tokens, valid, actions = [], [], [], []
    for start in range(0, len(frames), k):
        n = min(k, len(frames) - start)
        out = g.segment(feats[start:start + n], intrinsics, k)
        per_frame += [{name: v[0, i] for name, v in out.items()} for i in range(n)]
        tokens.append(out["token"][0])
        valid.append(np.arange(k) < n)
        segs = tokens[-(K // k):]
        clip_tokens = np.zeros((K, engine.D), np.float32)
        clip_valid = np.zeros(K, bool)
        clip_tokens[:len(segs) * k] = np.concatenate(segs)
        clip_valid[:len(segs) * k] = np.concatenate(valid[-(K // k):])
        actions.append(g.clip(clip_tokens, clip_valid))
    return per_frame, actions


@pytest.mark.parametrize("n, precision, engine_name", [
    (19, "fp32", "ort"), (8, "fp32", "ort"), (3, "fp32", "ort"), (19, "int8", "ort"),
    *(pytest.param(19, p, "openvino", marks=needs_openvino, id=f"19-{p}-openvino") for p in ("fp32", "bf16", "int8"))])
def test_segment_mode_equals_the_graphs_on_aligned_windows(bundle, n, precision, engine_name, tmp_path):
    """On either engine, at every precision it offers: the engine's graphs run offline are the reference."""
    folder, _ = bundle
    engine = Engine.load(folder, EngineOptions(precision=precision, engine=engine_name, cache_dir=str(tmp_path)))
    frames, intrinsics = frames_and_intrinsics(n, engine)
    per_frame, actions = split(stream_all(engine, frames, intrinsics))
    ref_frames, ref_actions = offline_reference(folder, engine, frames, intrinsics, precision, engine_name)
    assert [r.frame_index for r in per_frame] == list(range(n))
    for got, want in zip(per_frame, ref_frames, strict=True):
        np.testing.assert_allclose(got.joints2d_input, want["joints2d"], **TOL)
        np.testing.assert_allclose(np.concatenate([h.joints3d_m for h in got.hands]), want["joints3d"], **TOL)
        np.testing.assert_allclose(got.object_prob, want["object_prob"], **TOL)
        np.testing.assert_allclose(got.hand_type_prob, want["hand_type_prob"], **TOL)
        np.testing.assert_allclose(got.token, want["token"], **TOL)
    assert len(actions) == len(ref_actions) == -(-n // engine.k)  # one per segment, the last partial
    for got, want in zip(actions, ref_actions):
        np.testing.assert_allclose(got.action_prob, want, **TOL)


def test_actions_at_a_segment_boundary_use_exactly_the_last_K_sampled_frames(bundle):
    """Changing a frame changes the actions whose window holds it and no other."""
    engine = Engine.load(bundle[0])
    frames, intrinsics = frames_and_intrinsics(24, engine)
    _, base = split(stream_all(engine, frames, intrinsics))
    changed = frames.copy()
    changed[3] = 255 - changed[3]
    _, other = split(stream_all(engine, changed, intrinsics))
    for a, b in zip(base, other, strict=True):
        in_window = a.first_frame_index <= 3 <= a.frame_index
        assert in_window == (not np.allclose(a.action_prob, b.action_prob, rtol=0, atol=1e-7))
    assert [(a.first_frame_index, a.frame_index, a.window_frames) for a in base] == [
        (0, 3, 4), (0, 7, 8), (4, 11, 8), (8, 15, 8), (12, 19, 8), (16, 23, 8)]


def test_sliding_mode_gives_each_frame_the_window_of_the_last_k(bundle):
    folder, _ = bundle
    engine = Engine.load(folder, EngineOptions(pose_mode="sliding"))
    k = engine.k
    frames, intrinsics = frames_and_intrinsics(11, engine)
    per_frame, actions = split(stream_all(engine, frames, intrinsics))
    g = OfflineGraphs(folder)
    feats = g.features(frames)
    for i, got in enumerate(per_frame):
        window = feats[max(0, i - k + 1):i + 1]  # padded at the end while the stream is young
        want = g.segment(window, intrinsics, k)
        pos = len(window) - 1
        np.testing.assert_allclose(got.joints2d_input, want["joints2d"][0, pos], **TOL)
        np.testing.assert_allclose(got.object_prob, want["object_prob"][0, pos], **TOL)
    # Actions still come from aligned segments: the same as segment mode.
    _, segment_actions = split(stream_all(Engine.load(folder), frames, intrinsics))
    for a, b in zip(actions, segment_actions, strict=True):
        assert (a.first_frame_index, a.frame_index) == (b.first_frame_index, b.frame_index)
        np.testing.assert_allclose(a.action_prob, b.action_prob, **TOL)


def test_micro_batching_changes_nothing_but_the_encoder_calls(bundle):
    folder, _ = bundle
    frames, intrinsics = frames_and_intrinsics(10, Engine.load(folder))
    one = stream_all(Engine.load(folder), frames, intrinsics)
    batched_engine = Engine.load(folder, EngineOptions(micro_batch=3))
    stream = batched_engine.open_stream(intrinsics)
    three = []
    for i, f in enumerate(frames):
        three += stream.push(f, frame_index=i)
    three += stream.finish()
    assert stream.stats.encoder.count == 4  # 3 + 3 + 3 + 1
    assert [type(r) for r in one] == [type(r) for r in three]
    for a, b in zip(one, three):
        got = a.action_prob if isinstance(a, ActionResult) else a.joints2d_input
        want = b.action_prob if isinstance(b, ActionResult) else b.joints2d_input
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)


def test_streaming_matches_the_pytorch_model_on_a_whole_clip(bundle):
    torch = pytest.importorskip("torch")
    folder, model = bundle
    engine = Engine.load(folder)
    frames, intrinsics = frames_and_intrinsics(engine.K, engine, seed=3)
    per_frame, actions = split(stream_all(engine, frames, intrinsics))
    with torch.no_grad():
        out = model(torch.from_numpy(frames)[None], torch.ones(1, engine.K, dtype=torch.bool),
                    torch.from_numpy(intrinsics)[None])
    # The export tolerances: rtol 1e-3 / atol 1e-4, argmax exact.
    np.testing.assert_allclose(np.stack([r.joints2d_input for r in per_frame]), out["joints2d"][0].numpy(),
                               rtol=1e-3, atol=1e-3)
    np.testing.assert_allclose(np.stack([r.object_prob for r in per_frame]),
                               out["object_logits"][0].softmax(-1).numpy(), rtol=1e-3, atol=1e-4)
    np.testing.assert_allclose(actions[-1].action_prob, out["action_logits"][0].softmax(-1).numpy(), rtol=1e-3, atol=1e-4)
    assert [int(np.argmax(r.hand_type_prob[0])) for r in per_frame] == \
        out["hand_type_logits"][0, :, 0].argmax(-1).tolist()


def _avi_4x3(folder):
    """A 4:3 video file, and its decoded BGR frames."""
    import cv2

    clip = write_clip(folder / "a.avi", frames=13, width=120, height=90)
    cap, frames = cv2.VideoCapture(str(clip)), []
    while (ok_frame := cap.read())[0]:
        frames.append(ok_frame[1])
    return clip, frames


def _generated_sequence(folder):
    """A sequence rendered by fhtp-synth (FPHA layout: a folder of JPEG frames)."""
    import cv2

    from fhtp.train.data.synth.actions import ACTIONS
    from fhtp.train.data.synth.generate import SynthConfig, generate

    generate(SynthConfig(out=str(folder / "synth"), subjects=2, sequences_per_action=1, actions=(ACTIONS[0].name,),
                         frame_size=(160, 120), duration_scale=0.3))
    color = next((folder / "synth" / "Video_files").glob("Subject_1/*/*/color"))
    return color, [cv2.imread(str(p)) for p in sorted(color.glob("*.jpeg"))]


@pytest.mark.parametrize("make_source", [_avi_4x3, _generated_sequence], ids=["4:3 video", "generated sequence"])
def test_a_source_run_equals_the_stream_on_the_cropped_resized_frames(bundle, tmp_path, make_source):
    """Through the decoding thread: the same results as pushing the centre-cropped,
    resized RGB frames, with 2D joints mapped back to source pixels and the intrinsics
    following the crop and resize."""
    folder, _ = bundle
    engine = Engine.load(folder)
    source, frames = make_source(tmp_path)
    h, w = frames[0].shape[:2]
    camera = Intrinsics(w * 0.8, w * 0.8, w / 2, h / 2, w, h)
    with engine.run(str(source), intrinsics=camera) as run:
        results = list(run)
    n_sampled = len(range(0, len(frames), engine.spacing))
    assert run.status == "complete" and run.summary()["frames"]["sampled"] == n_sampled
    geometry = FrameGeometry.plan(w, h, *engine.input_size)
    k_input = geometry.intrinsics_to_input(camera).matrix()
    np.testing.assert_allclose(run.intrinsics_input.matrix(), k_input)
    prepared = [geometry.prepare(f, np.zeros((*engine.input_size[::-1], 3), np.uint8)) for f in frames]
    expected = stream_all(engine, np.stack(prepared[::engine.spacing]), k_input)
    (got_frames, got_actions), (want_frames, want_actions) = split(results), split(expected)
    assert [r.frame_index for r in got_frames] == list(range(0, len(frames), engine.spacing))
    for got, want in zip(got_frames, want_frames, strict=True):
        np.testing.assert_allclose(got.joints2d_input, want.joints2d_input, **TOL)
        np.testing.assert_allclose(got.hands[0].joints2d_px, geometry.to_source(got.joints2d_input[:21]), **TOL)
    for got, want in zip(got_actions, want_actions, strict=True):
        np.testing.assert_allclose(got.action_prob, want.action_prob, **TOL)


def test_two_hand_model_reports_left_and_right(tmp_path_factory):
    folder, _ = tiny_bundle(tmp_path_factory, num_hands=2)
    engine = Engine.load(folder)
    frames, intrinsics = frames_and_intrinsics(4, engine)
    per_frame, _ = split(stream_all(engine, frames, intrinsics))
    hands = per_frame[0].hands
    assert [h.hand for h in hands] == ["left", "right"]
    assert all(h.joints2d_px.shape == (21, 2) and h.joints3d_m.shape == (21, 3) for h in hands)
    assert all(h.hand_type is not None and len(h.hand_type_top3) == 3 for h in hands)


class LoopedSource(Source):
    """One frame repeated n times: a long file-like stream without a long file."""

    def __init__(self, n, width, height):
        super().__init__()
        self.n, self.i = n, 0
        self.frame = np.random.default_rng(0).integers(0, 256, (height, width, 3), dtype=np.uint8)
        self.info = SourceInfo("looped", "video", False, width, height, 30.0, n)

    def _grab(self):
        self.i += 1
        return self.i <= self.n

    def _retrieve(self):
        return self.frame


def test_memory_stays_flat_over_a_long_stream(bundle):
    """Bounded buffers: resident memory after 3000 sampled frames is what it was after 300
    (a coarse guard; the report gives the measured curve)."""
    engine = Engine.load(bundle[0])
    rss = {}
    with engine.run(LoopedSource(6000, 96, 72)) as run:
        for r in run:
            if isinstance(r, FrameResult) and r.frame_index in (600, 5998):
                rss[r.frame_index] = rss_mb()
    assert run.summary()["frames"]["processed"] == 3000
    assert rss[5998] - rss[600] < 5.0, rss
