"""The paper's Table 3, reproduced on a generated benchmark: the tiny preset trained with
each hand-type setting (none = HTT, aux, probs, text = FHTP) and with each global cue
removed from FHTP, on the same data and the same seeds, evaluated on the held-out test
subjects; mean ± std over seeds of action accuracy (per video), hand-type frame accuracy
and MEPE, as Markdown and JSON.

    python -m fhtp.train.ablation --root /work/data/synth-fpha --out /work/runs/ablation

Sizing for 2 CPU cores (21 runs in about 60-90 minutes): a run must stay near 3-4 minutes,
so use a shorter schedule (--epochs), and if the model does not learn in that budget a
smaller input (--set input_width=96 --set input_height=54 --set pose_scale_px=20
--set depth_scale=0.0005 keeps the pose parameterisation's units) and/or a benchmark of
the ambiguous action pairs (fhtp-synth --actions ...); the table header records all of it.

Every run writes its own run directory, result.json and its full test report (eval-test/,
as fhtp-eval --per-action writes it); an interrupted ablation started again with the same
--out skips the runs already finished and resumes the unfinished ones from their last epoch.
--jobs N trains N runs at once, each in its own process at --threads threads: on 2 cores
`--jobs 2 --threads 1` trains twice the frames per hour of one run at 2 threads, whose second
thread mostly waits at the barrier that ends each of the small model's ops (README, fhtp-train).
ablation.md adds each action's accuracy per setting: pairs that only a hand type separates show
there, not in the mean.
"""
from __future__ import annotations

import json
import multiprocessing
import multiprocessing.connection
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import click
import numpy as np

from fhtp.runtime.errors import FhtpCommand, FhtpError, first_line


@dataclass(frozen=True)
class Setting:
    key: str
    label: str  # the row label in the table
    overrides: dict


SETTINGS: tuple[Setting, ...] = (
    Setting("none", "HTT: no hand type", {"hand_type_feature": "none"}),
    Setting("aux", "hand type as auxiliary loss only", {"hand_type_feature": "aux"}),
    Setting("probs", "hand-type probabilities in F_agg", {"hand_type_feature": "probs"}),
    Setting("text", "FHTP: hand-type text embedding in F_agg", {"hand_type_feature": "text"}),
    Setting("text-no-image", "FHTP without the hand-feature cue F_H", {"hand_type_feature": "text", "global_cues": ["pose", "object"]}),
    Setting("text-no-pose", "FHTP without the pose cue F_P", {"hand_type_feature": "text", "global_cues": ["hand_feature", "object"]}),
    Setting("text-no-object", "FHTP without the object cue F_O", {"hand_type_feature": "text", "global_cues": ["hand_feature", "pose"]}),
)
REPORT_DIR = "eval-test"  # each run's full test report, as fhtp-eval writes it
RESULT = "result.json"  # a finished run's RunResult
METRICS = ("action_video_acc", "hand_type_acc", "mepe_mm", "action_window_acc", "object_acc", "mepe_ra_mm")


@dataclass
class RunResult:
    setting: str
    seed: int
    best_epoch: int | None
    train_s: float
    test: dict  # EvalReport.summary() on the test split


def run_one(setting: Setting, seed: int, prepared, test_set, spec, base_overrides: list[str], train_cfg, out: Path,
            log) -> RunResult:
    """Train one (setting, seed) and evaluate its best checkpoint on the test split."""
    import torch

    from fhtp.models.checkpoint import load_checkpoint
    from fhtp.train.data.dataset import clip_loader
    from fhtp.train.evaluate import compute_report, predict, write_report
    from fhtp.train.experiment import build_model, checkpoint_extra
    from fhtp.train.loop import BEST, fit

    run_dir = run_dir_of(out, setting.key, seed)
    done = finished_run(out, setting.key, seed)
    if done is not None:
        log(f"{setting.key} seed {seed}: done, reusing {run_dir / RESULT}")
        return done
    cfg = prepared.cfg.replace(**setting.overrides)
    model = build_model(cfg, prepared.taxonomy, seed=seed)
    tc = train_cfg.replace(seed=seed)
    resume = (run_dir / "last.safetensors").is_file()
    t0 = time.perf_counter()
    result = fit(model, prepared.train_set, prepared.val_set, tc, run_dir, labels=prepared.train_set.labels,
                 taxonomy=prepared.taxonomy, run_info={**spec.to_dict(), "ablation": setting.key},
                 extra=checkpoint_extra(prepared, spec), resume=resume, progress=False,
                 log=lambda line: log(f"  [{setting.key} s{seed}] {line}"))
    train_s = time.perf_counter() - t0 if not resume else result.elapsed_s
    best = load_checkpoint(run_dir / BEST)
    loader = clip_loader(test_set, batch_size=tc.batch_size, workers=tc.workers)
    with torch.no_grad():
        report = compute_report(predict(best.model, loader), best.labels, per_action=True)
    write_report(report, run_dir / REPORT_DIR, best.labels, extra={"checkpoint": str(run_dir / BEST), "split": "test"})
    rr = RunResult(setting=setting.key, seed=seed, best_epoch=result.best.get("epoch"), train_s=round(train_s, 1),
                   test=report.summary())
    (run_dir / RESULT).write_text(json.dumps(asdict(rr), indent=2) + "\n", encoding="utf-8")
    log(f"{setting.key} seed {seed}: test action {_pct(rr.test['action_video_acc'])}, hand type "
        f"{_pct(rr.test['hand_type_acc'])}, MEPE {_mm(rr.test['mepe_mm'])} ({train_s / 60:.1f} min)")
    return rr


def run_dir_of(out: Path, setting_key: str, seed: int) -> Path:
    """Where one (setting, seed) run keeps its checkpoints, result.json and test report."""
    return out / "runs" / f"{setting_key}-seed{seed}"


def finished_run(out: Path, setting_key: str, seed: int) -> RunResult | None:
    """The run's result when it has finished (trained and evaluated), else None."""
    path = run_dir_of(out, setting_key, seed) / RESULT
    return RunResult(**json.loads(path.read_text(encoding="utf-8"))) if path.is_file() else None


def seed_stat(values: list[float]) -> dict:
    """mean, sample std (0.0 for one value) and the values over seeds; None for no values."""
    return {"mean": float(np.mean(values)) if values else None,
            "std": float(np.std(values, ddof=1)) if len(values) > 1 else (0.0 if values else None),
            "values": values}


def summarise(results: list[RunResult]) -> list[dict]:
    """One row per setting (in SETTINGS order): mean and sample std over seeds of each metric."""
    rows = []
    for s in SETTINGS:
        runs = [r for r in results if r.setting == s.key]
        if not runs:
            continue
        row = {"setting": s.key, "label": s.label, "seeds": sorted(r.seed for r in runs),
               "train_min_mean": float(np.mean([r.train_s for r in runs])) / 60}
        for m in METRICS:
            values = [r.test[m] for r in runs if r.test.get(m) is not None]
            row[m] = seed_stat(values)
        rows.append(row)
    return rows


def per_action_rows(results: list[RunResult], out: Path) -> dict[str, dict[str, dict]]:
    """{action: {setting: mean/std/values of its per-video accuracy over seeds}}, from each
    run's test report (out/runs/<setting>-seed<seed>/eval-test/metrics.json); runs without
    one are left out."""
    values: dict[str, dict[str, list[float]]] = {}
    for r in results:
        path = run_dir_of(out, r.setting, r.seed) / REPORT_DIR / "metrics.json"
        if not path.is_file():
            continue
        for action, row in (json.loads(path.read_text(encoding="utf-8")).get("per_action") or {}).items():
            if row.get("action_video_acc") is not None:
                values.setdefault(action, {}).setdefault(r.setting, []).append(row["action_video_acc"])
    return {action: {key: seed_stat(v) for key, v in by_setting.items()} for action, by_setting in values.items()}


def _pct(x):
    return "n/a" if x is None else f"{100 * x:.1f}%"


def _mm(x):
    return "n/a" if x is None else f"{x:.1f} mm"


def _cell(stat: dict, scale: float, digits: int) -> str:
    if stat["mean"] is None:
        return "–"
    if len(stat["values"]) < 2:  # one seed has no spread to show; "± 0.0" would claim one
        return f"{scale * stat['mean']:.{digits}f}"
    return f"{scale * stat['mean']:.{digits}f} ± {scale * stat['std']:.{digits}f}"


def table_markdown(rows: list[dict], header: str) -> str:
    lines = [header, "",
             "| setting | action acc. (%) ↑ | hand-type acc. (%) ↑ | MEPE (mm) ↓ | action acc. per window (%) | MEPE-RA (mm) |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['label']} | {_cell(r['action_video_acc'], 100, 1)} | {_cell(r['hand_type_acc'], 100, 1)} | "
                     f"{_cell(r['mepe_mm'], 1, 1)} | {_cell(r['action_window_acc'], 100, 1)} | {_cell(r['mepe_ra_mm'], 1, 1)} |")
    return "\n".join(lines) + "\n"


def per_action_markdown(per_action: dict[str, dict[str, dict]]) -> str:
    """Actions as rows, the settings that have reports as columns; empty when none has."""
    keys = [s.key for s in SETTINGS if any(s.key in row for row in per_action.values())]
    if not keys:
        return ""
    lines = ["Action accuracy per video (%) on the test split, per action, mean ± std over seeds:", "",
             "| action | " + " | ".join(keys) + " |", "|---|" + "---|" * len(keys)]
    for action, row in per_action.items():
        lines.append(f"| {action} | " + " | ".join(_cell(row[k], 100, 0) if k in row else "–" for k in keys) + " |")
    return "\n".join(lines) + "\n"


class RunsFailed(FhtpError):
    """Runs of a --jobs ablation whose process failed (each said why on stderr)."""


def _log_line(out: Path, line: str) -> None:
    """A progress line to stderr and to out/ablation.log (from any of the ablation's processes)."""
    click.echo(line, err=True)
    with open(out / "ablation.log", "a", encoding="utf-8") as f:
        f.write(line + "\n")


def _open_data(spec, cfg, overrides: list[str], train_cfg):
    """The prepared training data and the test split every run is trained and evaluated on."""
    from fhtp.train.experiment import open_split, prepare_data

    prepared = prepare_data(spec, cfg, list(overrides), seed=0, skin_tone_prob=train_cfg.skin_tone_prob)
    return prepared, open_split(spec, "test", prepared.cfg, prepared.taxonomy, training=False)


def _run_in_process(setting_key: str, seed: int, setup: dict) -> None:
    """One (setting, seed) run in a process of its own (a --jobs ablation): its result is the
    run's result.json. A user-facing error is one line on stderr and the exit code."""
    import torch

    from fhtp.models.config import FHTPConfig
    from fhtp.train.experiment import DataSpec
    from fhtp.train.optim import TrainConfig

    torch.set_num_threads(setup["threads"])
    out = Path(setup["out"])
    try:
        cfg = FHTPConfig.from_dict(setup["model"], source="fhtp-ablation")
        train_cfg = TrainConfig.from_dict(setup["train"], source="fhtp-ablation")
        spec = DataSpec(**setup["spec"])
        prepared, test_set = _open_data(spec, cfg, setup["overrides"], train_cfg)
        run_one(next(s for s in SETTINGS if s.key == setting_key), seed, prepared, test_set, spec, setup["overrides"],
                train_cfg, out, lambda line: _log_line(out, line))
    except FhtpError as e:
        click.echo(f"fhtp-ablation: {setting_key} seed {seed}: {first_line(e)}", err=True)
        sys.exit(e.exit_code)


def run_in_processes(todo: list[tuple[str, int]], setup: dict, jobs: int) -> None:
    """Train the (setting, seed) runs of `todo`, `jobs` at a time, each in a fresh process
    (spawned: no thread pool inherited); raises RunsFailed naming the runs whose process failed,
    after the others have finished."""
    context = multiprocessing.get_context("spawn")
    pending, running, failed = list(todo), {}, {}
    while pending or running:
        while pending and len(running) < jobs:
            key, seed = pending.pop(0)
            proc = context.Process(target=_run_in_process, args=(key, seed, setup), name=f"{key}-seed{seed}")
            proc.start()
            running[proc.sentinel] = (proc, key, seed)
        for sentinel in multiprocessing.connection.wait(list(running)):
            proc, key, seed = running.pop(sentinel)
            proc.join()
            if proc.exitcode != 0:
                failed[(key, seed)] = f"{key} seed {seed} (exit code {proc.exitcode})"
    if failed:
        named = [failed[run] for run in todo if run in failed]  # in the order of the runs, not of their ends
        raise RunsFailed(f"{len(named)} run(s) failed: {', '.join(named)}; the finished runs are kept, and the "
                         f"same command trains the failed ones again")


@click.command("fhtp-ablation", cls=FhtpCommand)
@click.option("--data", "data_kind", type=click.Choice(["fpha", "h2o", "synth"]), default="synth", show_default=True)
@click.option("--root", required=True, type=click.Path(exists=True, file_okay=False), help="The benchmark (e.g. an fhtp-synth tree).")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Where runs/, ablation.md and ablation.json go.")
@click.option("--seeds", default="0,1,2", show_default=True, help="Comma-separated seeds; every setting uses all of them.")
@click.option("--settings", "setting_keys", default=",".join(s.key for s in SETTINGS), show_default=True,
              help="Comma-separated settings to run.")
@click.option("--preset", default="tiny", show_default=True)
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help="Model config override for every run.")
@click.option("--epochs", type=click.IntRange(min=1), default=6, show_default=True, help="Epochs per run (shorter than the headline model).")
@click.option("--frame-epochs", type=click.IntRange(min=0),
              help="How many of them are the single-frame stage (default: the preset's share of --epochs).")
@click.option("--lr-step", "lr_step_epochs", type=click.IntRange(min=1),
              help="The step schedule's epochs between lr drops (default: the preset's; a cosine preset ignores it).")
@click.option("--batch-size", type=click.IntRange(min=1), help="Default: the preset's.")
@click.option("--skin-tone-augment", "skin_tone_prob", type=click.FloatRange(min=0, max=1), default=0.0,
              show_default=True, help="Share of training clips whose skin is re-coloured (as fhtp-train's; the demo "
                                      "recipe: 0.5).")
@click.option("--workers", type=click.IntRange(min=0), help="Loader workers (default: the preset's).")
@click.option("--cache-dir", type=click.Path(file_okay=False))
@click.option("--threads", type=click.IntRange(min=1), default=1, show_default=True,
              help="PyTorch CPU threads per run (on shared cores one is often faster than two).")
@click.option("--jobs", type=click.IntRange(min=1), default=1, show_default=True,
              help="Runs trained at once, each in its own process (2 cores: --jobs 2 --threads 1).")
def main(data_kind, root, out_dir, seeds, setting_keys, preset, overrides, epochs, frame_epochs, lr_step_epochs,
         batch_size, skin_tone_prob, workers, cache_dir, threads, jobs):
    """Train and evaluate every (setting, seed); write ablation.md and ablation.json into --out."""
    import torch

    torch.set_num_threads(threads)
    from fhtp.models.config import preset_config
    from fhtp.runtime.stats import usable_cores
    from fhtp.train.experiment import DataSpec
    from fhtp.train.optim import train_preset

    try:
        seed_list = [int(s) for s in seeds.split(",") if s.strip()]
    except ValueError:
        raise click.BadParameter(f"{seeds!r}: expected comma-separated integers", param_hint="--seeds") from None
    by_key = {s.key: s for s in SETTINGS}
    chosen = [k.strip() for k in setting_keys.split(",") if k.strip()]
    unknown = [k for k in chosen if k not in by_key]
    if unknown:
        raise click.BadParameter(f"unknown setting(s) {', '.join(unknown)}; choose from {', '.join(by_key)}",
                                 param_hint="--settings")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    def log(line: str) -> None:
        _log_line(out, line)

    cfg = preset_config(preset).with_overrides(list(overrides))
    tc = train_preset(preset).with_epochs(epochs, frame_epochs, lr_step_epochs=lr_step_epochs, batch_size=batch_size,
                                          workers=workers, skin_tone_prob=skin_tone_prob)
    spec = DataSpec(data=data_kind, root=root, cache_dir=cache_dir)
    prepared, test_set = _open_data(spec, cfg, list(overrides), tc)
    log(f"ablation: {len(chosen)} settings x {len(seed_list)} seeds, each {tc.schedule_text()} "
        f"(batch {tc.batch_size}, {len(prepared.train_set)} training clips per epoch), "
        f"{len(test_set)} test windows{f', {jobs} runs at once' if jobs > 1 else ''}")
    t0 = time.perf_counter()
    runs = [(k, seed) for seed in seed_list for k in chosen]
    if jobs > 1:
        todo = [(k, seed) for k, seed in runs if finished_run(out, k, seed) is None]
        if todo:
            # The frame cache is built here, on every core, before the runs start: each would
            # otherwise decode the same missing sequences beside the other.
            cores = usable_cores()
            for dataset in (prepared.train_set, prepared.val_set, test_set):
                if dataset is not None:
                    dataset.warm_cache(processes=cores)
            run_in_processes(todo, {"model": cfg.to_dict(), "train": tc.to_dict(), "spec": asdict(spec),
                                    "overrides": list(overrides), "threads": threads, "out": str(out)}, jobs)
    results = [run_one(by_key[k], seed, prepared, test_set, spec, list(overrides), tc, out, log) for k, seed in runs]
    rows = summarise(results)
    header = (f"Ablation (paper Table 3 shape) on `{root}` ({data_kind}), preset `{preset}`"
              f"{' with ' + ' '.join(overrides) if overrides else ''}: {tc.schedule_text()}"
              f"{f', skin re-colouring on {tc.skin_tone_prob:g} of the training clips' if tc.skin_tone_prob else ''}"
              f" per run, seeds {', '.join(map(str, seed_list))}; "
              f"test split (held-out subjects), mean ± std over seeds. Action accuracy is per video.")
    per_action = per_action_rows(results, out)
    (out / "ablation.md").write_text(table_markdown(rows, header) + "\n" + per_action_markdown(per_action),
                                     encoding="utf-8")
    (out / "ablation.json").write_text(json.dumps(
        {"header": header, "rows": rows, "per_action": per_action, "runs": [asdict(r) for r in results],
         "train": tc.to_dict(), "model_overrides": list(overrides), "wall_min": (time.perf_counter() - t0) / 60},
        indent=2) + "\n", encoding="utf-8")
    click.echo(table_markdown(rows, header))


if __name__ == "__main__":
    main()
