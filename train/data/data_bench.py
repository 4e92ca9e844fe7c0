"""Measure the data layer's throughput: clips through a DataLoader with and without the
decode cache, in sampled frames per second (the number the training loop consumes).

    python -m fhtp.train.data.data_bench ROOT [--data synth] [--preset tiny] [--workers 2] [--items 64]
"""
from __future__ import annotations

import json
import shutil
import tempfile
import time

import click


def measure(data: str, root: str, preset: str = "tiny", workers: int = 2, items: int = 64, batch_size: int = 4,
            training: bool = True) -> dict:
    """Frames/s of decoding clips (a) from the dataset's image files, (b) building the cache,
    (c) from the warm cache; each through a DataLoader with `workers` processes."""
    from torch.utils.data import Subset

    from fhtp.models.config import preset_config

    from .dataset import clip_loader, describe_dataset, open_dataset

    info = describe_dataset(data, root)
    cfg = preset_config(preset, num_hands=info.num_hands, num_actions=len(info.labels.actions),
                        num_objects=len(info.labels.objects))
    cache = tempfile.mkdtemp(prefix="fhtp-cache-")
    out = {"input_size": list(cfg.input_size), "clip_length": cfg.clip_length, "spacing": cfg.spacing, "workers": workers}
    try:
        def run(cache_dir, label):
            ds = open_dataset(data, root, "train", cfg, training=training, cache_dir=cache_dir)
            sub = Subset(ds, list(range(min(items, len(ds)))))
            loader = clip_loader(sub, batch_size=batch_size, workers=workers)
            t0 = time.perf_counter()
            frames = 0
            for batch in loader:
                frames += int(batch["valid"].sum())
            dt = time.perf_counter() - t0
            out[label] = {"frames": frames, "seconds": round(dt, 3), "frames_per_s": round(frames / dt, 1)}
            return ds

        run(None, "decode_files")
        ds = open_dataset(data, root, "train", cfg, training=training, cache_dir=cache)
        t0 = time.perf_counter()
        ds.warm_cache()
        dt = time.perf_counter() - t0
        total = sum(r.num_frames for r in ds.records)
        out["cache_build"] = {"frames": total, "seconds": round(dt, 3), "frames_per_s": round(total / dt, 1)}
        run(cache, "warm_cache")
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    return out


@click.command()
@click.argument("root", type=click.Path(exists=True, file_okay=False))
@click.option("--data", default="synth", type=click.Choice(["fpha", "h2o", "synth"]), show_default=True)
@click.option("--preset", default="tiny", show_default=True)
@click.option("--workers", default=2, show_default=True)
@click.option("--items", default=64, show_default=True, help="Clips per measurement.")
def main(root, data, preset, workers, items):
    click.echo(json.dumps(measure(data, root, preset, workers, items), indent=2))


if __name__ == "__main__":  # pragma: no cover
    main()
