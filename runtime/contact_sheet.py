"""A contact sheet: evenly spaced frames of a video (e.g. fhtp-run's annotated --video) tiled
into one image, so a run's predictions can be judged at a glance.

    python -m fhtp.runtime.contact_sheet runs/demo/demo.mp4 docs/demo_contact_sheet.png --frames 12
"""
from __future__ import annotations

import sys
from pathlib import Path

import click
import cv2
import numpy as np

from .errors import FhtpCommand, FhtpError


def read_frames(video: str | Path, count: int) -> list[tuple[int, np.ndarray]]:
    """(index, BGR frame) of `count` frames evenly spaced over the video, first to last. Two
    passes (count, then keep the picked frames), so memory holds only the picks."""
    total = sum(1 for _ in _frames(video))
    if not total:
        raise FhtpError(f"{video}: no frames")
    picks = set(np.linspace(0, total - 1, min(count, total)).round().astype(int).tolist())
    return [(i, frame) for i, frame in enumerate(_frames(video)) if i in picks]


def _frames(video: str | Path):
    cap = cv2.VideoCapture(str(video))
    if not cap.isOpened():
        raise FhtpError(f"{video}: not a readable video")
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                return
            yield frame
    finally:
        cap.release()


def contact_sheet(frames: list[tuple[int, np.ndarray]], columns: int, tile_width: int) -> np.ndarray:
    """Tiles of tile_width pixels, `columns` per row, each labelled with its frame index."""
    h, w = frames[0][1].shape[:2]
    tile_h = round(h * tile_width / w)
    rows = -(-len(frames) // columns)
    sheet = np.full((rows * tile_h, columns * tile_width, 3), 255, np.uint8)
    for n, (index, frame) in enumerate(frames):
        tile = cv2.resize(frame, (tile_width, tile_h), interpolation=cv2.INTER_AREA)
        cv2.putText(tile, f"frame {index}", (6, tile_h - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1,
                    cv2.LINE_AA)
        r, c = divmod(n, columns)
        sheet[r * tile_h:(r + 1) * tile_h, c * tile_width:(c + 1) * tile_width] = tile
    return sheet


@click.command("contact_sheet", cls=FhtpCommand)
@click.argument("video", type=click.Path(exists=True, dir_okay=False))
@click.argument("out_png", type=click.Path(dir_okay=False))
@click.option("--frames", "count", type=click.IntRange(min=1, max=64), default=12, show_default=True)
@click.option("--columns", type=click.IntRange(min=1, max=16), default=4, show_default=True)
@click.option("--tile-width", type=click.IntRange(min=64, max=1920), default=480, show_default=True)
def main(video, out_png, count, columns, tile_width):
    """Tile COUNT evenly spaced frames of VIDEO into OUT_PNG."""
    sheet = contact_sheet(read_frames(video, count), columns, tile_width)
    Path(out_png).parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out_png), sheet):
        raise FhtpError(f"{out_png}: could not be written")
    click.echo(f"wrote {out_png}", err=True)


if __name__ == "__main__":
    sys.exit(main())
