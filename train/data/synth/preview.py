"""A picture of generated frames: 12 actions mid-manipulation in a 4 x 3 grid (docs/synth_frames.png).

    python -m fhtp.train.data.synth.preview docs/synth_frames.png
"""
from __future__ import annotations

import click
import cv2
import numpy as np

from .actions import ACTIONS
from .generate import Job, SynthConfig, final_types, intrinsics_matrix, simulate, visibility
from .render import SequenceRenderer

# (action index, point in the manipulation phase, layout)
PICKS = ((0, 0.45, "fpha"), (2, 0.5, "fpha"), (3, 0.35, "fpha"), (11, 0.5, "fpha"), (15, 0.5, "h2o"), (6, 0.5, "fpha"),
         (9, 0.5, "fpha"), (13, 0.6, "fpha"), (1, 0.8, "h2o"), (16, 0.5, "fpha"), (10, 0.55, "fpha"), (8, 0.5, "h2o"))


def preview_grid(seed: int = 0, tile: tuple[int, int] = (288, 162)) -> np.ndarray:
    """(3 * h, 4 * w, 3) uint8 RGB: one labelled frame of each of 12 generated sequences."""
    W, H = tile
    tiles = []
    for k, (ai, frac, fmt) in enumerate(PICKS):
        cfg = SynthConfig(format=fmt, seed=seed)
        nat = cfg.native
        sim, rng = simulate(cfg, Job(1 + k % 6, ai, k // 6))
        types = final_types(sim, visibility(sim, intrinsics_matrix(nat, (nat["width"], nat["height"])),
                                            (nat["width"], nat["height"])))
        renderer = SequenceRenderer(sim, intrinsics_matrix(nat, (W, H)), W, H, rng)
        P = {n: (a, b) for n, a, b in sim.phases}
        f = int(P["manipulate"][0] + frac * (P["manipulate"][1] - P["manipulate"][0]))
        for i in range(f + 1):  # in order: motion blur looks at the previous frame
            img = renderer.render(i)
        img = img.copy()
        cv2.rectangle(img, (0, 0), (W, 14), (0, 0, 0), -1)
        cv2.putText(img, f"{ACTIONS[ai].name} | {types['right'][f]}", (3, 10), cv2.FONT_HERSHEY_SIMPLEX, 0.33,
                    (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(img)
    return np.concatenate([np.concatenate(tiles[i:i + 4], 1) for i in range(0, 12, 4)], 0)


@click.command()
@click.argument("out", type=click.Path(dir_okay=False))
@click.option("--seed", default=0, show_default=True)
def main(out, seed):
    """Write the preview grid as a 256-colour PNG (small enough for a README)."""
    from PIL import Image

    Image.fromarray(preview_grid(seed)).quantize(colors=256, method=Image.Quantize.MEDIANCUT,
                                                 dither=Image.Dither.FLOYDSTEINBERG).save(out, optimize=True)


if __name__ == "__main__":  # pragma: no cover
    main()
