"""How fhtp-run's results on a generated clip agree with the clip's ground truth: what a
viewer of the demo sees, as numbers (the test split's figures can hold while the demo clip,
a subject the model never saw, loses the hand).

    python -m fhtp.train.data.synth.video sample.mp4 --actions ... --truth sample-truth.json
    fhtp-run sample.mp4 --out run
    python -m fhtp.train.clip_check run/results.jsonl sample-truth.json

Per sampled frame of the right hand: missed (in view, called Invisible), phantom (out of
view, given a visible type), the 2D joint error where the hand is in view (pixels of a
480-wide frame, as fhtp-eval reports it), and whether the action label shown at that frame
(the latest one fhtp-run emitted) is the frame's true action. Per action of the clip (a run of
sampled frames with one true action): whether the label shown on its last frame is that action
(the label followed it), and how many sampled frames of it passed before the label first was
(its lag): a count of frames hangs on a few frames of one slow change, the followed actions do not.
"""
from __future__ import annotations

import json
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import click
import numpy as np

from fhtp.models.taxonomy import INVISIBLE
from fhtp.runtime.errors import FhtpCommand, FhtpError

from .evaluate import REFERENCE_WIDTH_PX

HAND = "right"  # the generated clip's one hand (FPHA layout)


@dataclass(frozen=True)
class ClipCheck:
    frames: int  # sampled frames with a result and a truth
    in_view: int
    missed: int  # in view, called Invisible
    out_of_view: int
    phantom: int  # out of view, given a visible type
    err2d_mean_px: float | None  # over the in-view frames' joints, px of a 480-wide frame
    err2d_median_px: float | None
    action_frames: int  # frames after fhtp-run's first action label
    action_correct: int
    label_changes: int
    actions: int  # runs of sampled frames with one true action
    actions_followed: int  # actions whose last sampled frame shows that action's label
    label_lag_frames: tuple[int | None, ...]  # per action: sampled frames before its label first shows; None: never

    def to_dict(self) -> dict:
        return asdict(self)

    def lines(self) -> list[str]:
        def share(n: int, of: int) -> str:
            return f"{n} of {of} ({100.0 * n / of:.1f} %)" if of else f"{n} of 0"

        def px(v: float | None) -> str:
            return "n/a" if v is None else f"{v:.1f} px"

        lags = ["never" if lag is None else str(lag) for lag in self.label_lag_frames]
        return [f"{self.frames} sampled frames",
                f"hand in view, called {INVISIBLE}: {share(self.missed, self.in_view)}",
                f"hand out of view, given a visible type: {share(self.phantom, self.out_of_view)}",
                f"2D joint error where the hand is in view (px at {REFERENCE_WIDTH_PX} wide): "
                f"mean {px(self.err2d_mean_px)}, median {px(self.err2d_median_px)}",
                f"action label right: {share(self.action_correct, self.action_frames)}; "
                f"the label changed {self.label_changes} times",
                f"actions the label followed: {self.actions_followed} of {self.actions}; sampled frames before "
                f"each one's label showed: {', '.join(lags)}"]


@dataclass
class _ActionRun:
    """One run of sampled frames with one true action, as the label shown on them went."""

    action: str
    frames: int = 0
    lag: int | None = None  # sampled frames before the label first showed the action
    last_label: str | None = None


def _read_json_lines(path: Path) -> list[dict]:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise FhtpError(f"{path}: cannot read ({e.strerror or e})") from None
    rows = []
    for n, line in enumerate(text.splitlines(), 1):
        if line.strip():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as e:
                raise FhtpError(f"{path}:{n}: not a JSON line ({e.msg})") from None
    return rows


def _read_truth(path: Path) -> dict:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise FhtpError(f"{path}: cannot read ({e.strerror or e})") from None
    except json.JSONDecodeError as e:
        raise FhtpError(f"{path}: not JSON ({e.msg}); expected a --truth file of fhtp.train.data.synth.video") from None
    if not isinstance(data, dict) or not isinstance(data.get("frames"), list) or "size" not in data:
        raise FhtpError(f"{path}: no 'frames' and 'size' (not a --truth file of fhtp.train.data.synth.video)")
    return data


def check_clip(results: str | Path, truth: str | Path) -> ClipCheck:
    """Compare fhtp-run's results.jsonl with the clip's --truth file."""
    results, truth = Path(results), Path(truth)
    data = _read_truth(truth)
    frames_truth = {row["frame"]: row for row in data["frames"]}
    scale = REFERENCE_WIDTH_PX / float(data["size"][0])
    in_view = missed = out_of_view = phantom = action_frames = action_correct = changes = 0
    errors: list[np.ndarray] = []
    label = None
    scored = 0
    runs: list[_ActionRun] = []
    for row in _read_json_lines(results):
        kind = row.get("type")
        if kind == "action" and row.get("label"):
            changes += label is not None and row["label"]["name"] != label
            label = row["label"]["name"]
        if kind != "frame" or row.get("frame") not in frames_truth:
            continue
        gt = frames_truth[row["frame"]]
        hand = next((h for h in row.get("hands", []) if h.get("hand") == HAND), None)
        if hand is None:
            raise FhtpError(f"{results}: frame {row['frame']} has no {HAND} hand (a two-hand model's results?)")
        scored += 1
        called_invisible = hand["hand_type"]["name"] == INVISIBLE
        if gt[HAND]["in_view"]:
            in_view += 1
            missed += called_invisible
            d = np.asarray(hand["joints2d_px"], float) - np.asarray(gt[HAND]["joints2d_px"], float)
            errors.append(np.hypot(d[:, 0], d[:, 1]) * scale)
        else:
            out_of_view += 1
            phantom += not called_invisible
        if label is not None:
            action_frames += 1
            action_correct += label == gt["action"]
        if not runs or runs[-1].action != gt["action"]:
            runs.append(_ActionRun(gt["action"]))
        run = runs[-1]
        if run.lag is None and label == run.action:
            run.lag = run.frames
        run.frames += 1
        run.last_label = label
    if not scored:
        raise FhtpError(f"{results}: no frame result matches a frame of {truth} (results of another clip?)")
    err = np.concatenate(errors) if errors else None
    return ClipCheck(scored, in_view, missed, out_of_view, phantom,
                     None if err is None else float(err.mean()), None if err is None else float(np.median(err)),
                     action_frames, action_correct, changes, len(runs),
                     sum(r.last_label == r.action for r in runs), tuple(r.lag for r in runs))


@click.command("fhtp-clip-check", cls=FhtpCommand)
@click.argument("results", type=click.Path(dir_okay=False))
@click.argument("truth", type=click.Path(dir_okay=False))
@click.option("--json", "json_out", type=click.Path(dir_okay=False), help="Also write the figures to this JSON file.")
def main(results, truth, json_out):
    """Compare fhtp-run's RESULTS (results.jsonl) on a generated clip with the clip's TRUTH file."""
    check = check_clip(results, truth)
    for line in check.lines():
        click.echo(line)
    if json_out:
        Path(json_out).write_text(json.dumps(check.to_dict(), indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    sys.exit(main())
