"""Evaluate an exported bundle on one split, as a device runs it: every video of the split
streamed through the runtime's engine (fhtp.runtime; ONNX Runtime or OpenVINO, FP32 or
INT8) and its results reduced to the same report as fhtp-eval's for a checkpoint.

What differs from a checkpoint's evaluation is the streaming (the README's "Streaming"
section), not the metrics:
- frames: every sampled frame (each spacing-th) once, posed in the segment of k frames the
  stream put it in, where fhtp-eval poses it in the first covering window of K frames;
- windows: one per action update (after every segment, over the last K sampled frames, the
  first ones shorter), where fhtp-eval takes the covering windows. A video's action is the
  same reduction of its windows (argmax of the summed probabilities), so the early, short
  windows count too, as they do for a user watching the label.
A hand's pose counts where it is annotated and in front of the camera plane, as in fhtp-eval.
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from fhtp.models.checkpoint import CheckpointError, Labels
from fhtp.models.taxonomy import Taxonomy
from fhtp.runtime.engine import Engine, EngineOptions
from fhtp.runtime.geometry import Intrinsics
from fhtp.runtime.results import ActionResult, FrameResult
from fhtp.runtime.sources import ImageSequenceSource

from .data.augment import project
from .data.dataset import describe_dataset, load_split, pose_annotated
from .data.sequences import SequenceRecord
from .evaluate import EvalReport, Predictions, PredictionRows, compute_report, write_report
from .experiment import data_misfit

MANIFEST = "manifest.json"


class BundleEvalError(CheckpointError):
    """The bundle does not fit the data, or a video could not be streamed; one line."""


def is_bundle(path: str | Path) -> bool:
    """Whether path is an exported bundle's folder (it holds a manifest)."""
    return (Path(path) / MANIFEST).is_file()


def bundle_labels(engine: Engine) -> tuple[Labels, Taxonomy]:
    manifest = engine.manifest
    taxonomy = Taxonomy.from_dict(manifest.taxonomy, source=f"{engine.folder / MANIFEST} taxonomy")
    labels = manifest.labels
    return Labels(list(labels.actions), list(labels.objects), list(labels.hand_types)), taxonomy


def check_fits(engine: Engine, data: str, root: str | Path, labels: Labels, taxonomy: Taxonomy) -> None:
    """The bundle's label space against the data's: one line naming what differs."""
    misfit = data_misfit(engine.manifest.config, labels, describe_dataset(data, root, taxonomy), taxonomy, root,
                         what="bundle")
    if misfit:
        raise BundleEvalError(f"{engine.folder}: {misfit}")


def stream_record(engine: Engine, record: SequenceRecord) -> tuple[list[FrameResult], list[ActionResult], np.ndarray]:
    """One video through the engine with its own camera: its frame and action results, and
    the camera at the model input (3, 3), for projecting the ground truth."""
    # In the record's order: a result's frame index is then the record's frame position.
    source = ImageSequenceSource(list(record.frame_paths), record.sequence, natural_order=False)
    width, height = record.image_size
    K = record.intrinsics
    camera = Intrinsics(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(width), int(height))
    frames: list[FrameResult] = []
    actions: list[ActionResult] = []
    with engine.run(source, intrinsics=camera, stall_timeout_s=None) as run:
        # The true projection at the input: the recorded camera (fx and fy) through the
        # stream's crop and resize, as the data layer projects its 2D targets.
        input_camera = run.reader.geometry.intrinsics_to_input(camera).matrix().astype(np.float64)
        for result in run:
            (frames if isinstance(result, FrameResult) else actions).append(result)
    if run.problem:
        raise BundleEvalError(f"{record.sequence}: {run.problem}")
    return frames, actions, input_camera


def predict_bundle(engine: Engine, records: list[SequenceRecord],
                   progress: Callable[[int, int, str], None] | None = None) -> Predictions:
    """Stream every record through the engine; gather what fhtp.train.evaluate reduces."""
    hands = len(engine.hands)
    typed = len(engine.typed_hands)
    rows = PredictionRows()
    for i, rec in enumerate(records):
        frames, actions, input_camera = stream_record(engine, rec)
        for a in actions:
            rows.add_window(rec.sequence, int(rec.action), np.log(np.maximum(a.action_prob.astype(np.float64), 1e-30)))
        for r in frames:
            t = r.frame_index
            gt3d = rec.joints3d_m[t].astype(np.float64)
            rows.add_frame(rec.sequence, int(rec.frame_ids[t]), np.concatenate([h.joints3d_m for h in r.hands], axis=0),
                           gt3d, pose_annotated(gt3d, rec.joints_valid[t]), r.joints2d_input,
                           project(gt3d, input_camera), int(np.argmax(r.object_prob)), int(rec.object[t]),
                           rec.hand_type[t, hands - typed:],
                           None if r.hand_type_prob is None else np.argmax(r.hand_type_prob, axis=-1))
        if progress is not None:
            progress(i + 1, len(records), rec.sequence)
    return rows.predictions(num_hands=hands, typed_hands=typed, num_actions=len(engine.labels.actions),
                            has_hand_type=engine.has_hand_type, input_size=engine.input_size)


def evaluate_bundle(bundle: str | Path, data: str, root: str | Path, split: str = "test", *,
                    options: EngineOptions | None = None, out_dir: str | Path | None = None,
                    per_action: bool = False, hand_type_labels: str | Path | None = None,
                    progress: Callable[[int, int, str], None] | None = None,
                    sample_videos: int | None = None) -> tuple[EvalReport, list[Path]]:
    """Load the bundle, check it against the data, stream the split (sample_videos:
    fhtp.train.data.dataset.load_split), report. Returns (EvalReport, written paths); out_dir
    defaults to eval-SPLIT-BUNDLE in the working folder (never inside the bundle, whose files
    are hashed)."""
    bundle = Path(bundle)
    options = options or EngineOptions()
    engine = Engine.load(bundle, options)
    labels, taxonomy = bundle_labels(engine)
    check_fits(engine, data, root, labels, taxonomy)
    records, _, _ = load_split(data, root, split, taxonomy, hand_type_labels, sample_videos=sample_videos)
    if not records:
        raise BundleEvalError(f"{root}: split {split!r} has no videos")
    preds = predict_bundle(engine, records, progress)
    report = compute_report(preds, labels, per_action=per_action, subjects={r.sequence: r.subject for r in records})
    out = Path(out_dir) if out_dir else Path.cwd() / f"eval-{split}-{bundle.resolve().name}"
    paths = write_report(report, out, labels, extra={"bundle": str(bundle), "engine": options.engine,
                                                     "precision": engine.precision_used, "data": data,
                                                     "root": str(root), "split": split,
                                                     "sample_videos": sample_videos})
    return report, paths
