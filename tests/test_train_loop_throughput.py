"""python -m fhtp.benchmarks.train_loop_throughput: fhtp-train's loop with its loader, one row per
stage, worker count, count of training processes and (for several) BatchNorm kind, and its option
errors."""
import json

from click.testing import CliRunner
from synth_tree import SMALL_SETS, small_fpha_tree

from fhtp.benchmarks.train_loop_throughput import main
from fhtp.train.optim import train_preset


def _args(tree, *extra):
    args = ["--root", str(tree), "--threads", "1", *extra]
    for s in SMALL_SETS:
        args += ["--set", s]
    return args


def test_one_row_per_stage_and_worker_count_with_the_presets_batches(tmp_path_factory, tmp_path):
    out = tmp_path / "rows.json"
    result = CliRunner().invoke(main, _args(small_fpha_tree(tmp_path_factory), "--workers", "0,1", "--steps", "2",
                                            "--warmup", "1", "--skin-tone-augment", "0.5", "--out", str(out)))
    assert result.exit_code == 0, result.output
    report = json.loads(out.read_text())
    rows = report["rows"]
    assert [(r["stage"], r["workers"]) for r in rows] == [("frames", 0), ("frames", 1), ("clips", 0), ("clips", 1)]
    tiny = train_preset("tiny")
    assert rows[0]["batch"] == f"{tiny.frame_batch_size}x1" and rows[2]["batch"] == f"{tiny.batch_size}x8"
    assert all(r["train_frames_per_s"] > 0 and r["step_ms_median"] <= r["step_ms_p95"] for r in rows)
    assert "skin re-colouring 0.5" in report["header"]
    assert all(r["ranks"] == 1 for r in rows)
    assert "| clips | 1 | 1 | — | 1 | 4x8 |" in result.output  # workers, processes, BatchNorm, threads, batch


def test_training_processes_divide_the_presets_batch_and_count_every_ranks_frames(tmp_path_factory, tmp_path):
    out = tmp_path / "rows.json"
    result = CliRunner().invoke(main, _args(small_fpha_tree(tmp_path_factory), "--stages", "frames", "--workers", "0",
                                            "--ranks", "2", "--batchnorm", "per-process,synced", "--steps", "2",
                                            "--warmup", "1", "--out", str(out)))
    assert result.exit_code == 0, result.output
    row, synced = json.loads(out.read_text())["rows"]
    assert (row["batchnorm"], synced["batchnorm"]) == ("per-process", "synced")
    assert "| frames | 0 | 2 | synced | 1 |" in result.output
    assert row["ranks"] == 2 and row["batch"] == f"{train_preset('tiny').frame_batch_size // 2}x1"
    # Both ranks' frames over rank 0's time; of 2 measured steps the median is their mean.
    both_ranks = 2 * 2 * (train_preset("tiny").frame_batch_size // 2) / (2 * row["step_ms_median"] / 1e3)
    assert abs(row["train_frames_per_s"] - both_ranks) < 0.01 * both_ranks


def test_bad_lists_are_one_line_errors_naming_the_option(tmp_path_factory):
    tree = small_fpha_tree(tmp_path_factory)
    for option, value in (("--workers", "one"), ("--workers", "-1"), ("--stages", "frames,epochs"), ("--ranks", "0"),
                          ("--batchnorm", "global")):
        result = CliRunner().invoke(main, _args(tree, option, value))
        assert result.exit_code == 2, result.output
        assert option in result.output and "Traceback" not in result.output
