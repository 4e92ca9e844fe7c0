"""python -m fhtp.train.curves: the learning-curve figure of a run folder."""
from __future__ import annotations

import json

import matplotlib.pyplot as plt
import pytest

from fhtp.train.curves import plot_learning_curves


def _line(epoch, stage, heatmap=None):
    train = {"total": 3.0 / epoch, "action": 0.0 if stage == "frames" else 1.0 / epoch, "pose2d": 0.3, "depth": 0.9,
             "object": 0.7, "hand_type": 0.8}
    if heatmap is not None:
        train["heatmap"] = heatmap
    return {"epoch": epoch, "stage": stage, "train": train,
            "val": {"action_video_acc": 0.1 * epoch, "hand_type_acc": 0.5, "object_acc": 0.5, "mepe_mm": 50.0,
                    "mepe_ra_mm": 40.0, "mean_2d_err_px": 30.0}}


@pytest.mark.parametrize("heatmap", [None, 0.5])
def test_the_figure_draws_every_training_term_the_run_logged(tmp_path, monkeypatch, heatmap):
    lines = [_line(1, "frames", heatmap), _line(2, "clips", heatmap)]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    drawn = []
    monkeypatch.setattr(plt.Figure, "savefig", lambda fig, *a, **k: drawn.append(
        [t.get_text() for t in fig.axes[0].get_legend().get_texts()]))
    plot_learning_curves(tmp_path, tmp_path / "curves.png")  # the legend of the train-loss panel, as saved
    assert drawn and ("heatmap" in drawn[0]) == (heatmap is not None)
    assert {"total", "action", "pose2d", "depth", "object", "hand_type"} <= set(drawn[0])
