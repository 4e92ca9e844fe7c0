"""Learning curves of a run directory as one PNG: the training losses and the validation
figures per epoch, read from the run's metrics.jsonl.

    python -m fhtp.train.curves runs/demo-model docs/learning_curves.png
"""
from __future__ import annotations

import sys
from pathlib import Path

import click

from fhtp.runtime.errors import FhtpCommand, FhtpError

from .loop import METRICS_FILE, read_metrics

# (metrics key, panel title, scale to display units, unit)
VAL_PANELS = (
    (("action_video_acc", "action (per video)"), ("hand_type_acc", "hand type"), ("object_acc", "object")),
    (("mepe_mm", "MEPE"), ("mepe_ra_mm", "MEPE-RA")),
    (("mean_2d_err_px", "2D error"),),
)


def plot_learning_curves(run_dir: str | Path, out_png: str | Path, title: str | None = None) -> Path:
    """Four panels: train loss terms, validation accuracies (%), 3D errors (mm), 2D error (px)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = read_metrics(run_dir)
    if not lines:
        raise FhtpError(f"{run_dir}: no {METRICS_FILE} with epochs (not a fhtp-train run directory?)")
    epochs = [line["epoch"] for line in lines]
    fig, axes = plt.subplots(1, 4, figsize=(18, 4.2))
    ax = axes[0]
    keys = ["total", "action", "pose2d", "depth", "object", "hand_type"]
    if any("heatmap" in line["train"] for line in lines):  # runs with the training-only heatmap head
        keys.append("heatmap")
    for key in keys:
        # A term a stage does not train (the action in single-frame epochs) is 0: not drawn on a log axis.
        values = [line["train"].get(key) or float("nan") for line in lines]
        ax.plot(epochs, values, label=key, lw=2 if key == "total" else 1)
    ax.set_yscale("log")
    ax.set_title("train loss")
    ax.legend(fontsize=7)
    val = [(line["epoch"], line["val"]) for line in lines if line.get("val")]
    units = ("%", "mm", "px")
    for ax, panel, unit in zip(axes[1:], VAL_PANELS, units):
        for key, label in panel:
            points = [(e, v.get(key)) for e, v in val if v.get(key) is not None]
            if points:
                xs, ys = zip(*points)
                ys = [100 * y for y in ys] if unit == "%" else ys
                ax.plot(xs, ys, marker="o", ms=3, label=label)
        ax.set_title(f"validation ({unit})")
        ax.legend(fontsize=7)
    for ax in axes:
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
    fig.suptitle(title or str(run_dir))
    fig.tight_layout()
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=90)
    plt.close(fig)
    return out_png


@click.command("fhtp-curves", cls=FhtpCommand)
@click.argument("run_dir", type=click.Path(file_okay=False, exists=True))
@click.argument("out_png", type=click.Path(dir_okay=False))
@click.option("--title", help="Figure title (default: the run directory).")
def main(run_dir, out_png, title):
    """Plot RUN_DIR's learning curves (metrics.jsonl) into OUT_PNG."""
    click.echo(f"wrote {plot_learning_curves(run_dir, out_png, title)}", err=True)


if __name__ == "__main__":
    sys.exit(main())
