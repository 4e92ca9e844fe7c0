"""The ablation: its table (mean ± sample std over seeds, rows in the paper's order) and the command
that trains every setting and writes it."""
from __future__ import annotations

import json

import pytest

from fhtp.train.ablation import SETTINGS, RunResult, summarise, table_markdown


def result(setting, seed, acc, types, mepe):
    return RunResult(setting=setting, seed=seed, best_epoch=3, train_s=120.0,
                     test={"action_video_acc": acc, "hand_type_acc": types, "mepe_mm": mepe, "action_window_acc": acc,
                           "object_acc": 0.9, "mepe_ra_mm": mepe / 2})


def test_rows_hold_mean_and_sample_std_over_seeds():
    rows = summarise([result("text", 0, 0.90, 0.80, 10.0), result("text", 1, 0.96, 0.84, 14.0),
                      result("none", 0, 0.85, None, 11.0), result("none", 1, 0.87, None, 13.0)])
    assert [r["setting"] for r in rows] == ["none", "text"]  # SETTINGS order, not input order
    text = rows[1]
    assert text["action_video_acc"]["mean"] == pytest.approx(0.93)
    assert text["action_video_acc"]["std"] == pytest.approx(0.0424264, rel=1e-5)  # ddof=1
    assert text["mepe_mm"]["values"] == [10.0, 14.0]
    assert rows[0]["hand_type_acc"]["mean"] is None


def test_the_table_has_the_papers_columns_and_no_hand_type_for_htt():
    table = table_markdown(summarise([result("none", 0, 0.5, None, 20.0), result("text", 0, 0.75, 0.5, 10.0)]), "header")
    lines = table.splitlines()
    assert lines[0] == "header"
    assert "action acc. (%)" in lines[2] and "hand-type acc. (%)" in lines[2] and "MEPE (mm)" in lines[2]
    htt = next(line for line in lines if line.startswith("| HTT"))
    assert htt.split("|")[2].strip() == "50.0" and htt.split("|")[3].strip() == "–"  # one seed: no ± to show


def test_the_table_shows_a_spread_only_over_several_seeds():
    table = table_markdown(summarise([result("text", 0, 0.75, 0.5, 10.0), result("text", 1, 0.85, 0.5, 12.0)]), "h")
    fhtp = next(line for line in table.splitlines() if line.startswith("| FHTP"))
    assert fhtp.split("|")[2].strip() == "80.0 ± 7.1"


def test_every_setting_changes_the_model_config():
    from fhtp.models.config import preset_config

    base = preset_config("tiny")
    configs = {s.key: base.replace(**s.overrides) for s in SETTINGS}
    assert configs["none"].has_hand_type_head is False
    assert [configs[k].hand_type_feature for k in ("aux", "probs", "text")] == ["aux", "probs", "text"]
    for key, cue in (("text-no-image", "hand_feature"), ("text-no-pose", "pose"), ("text-no-object", "object")):
        assert cue not in configs[key].global_cues and len(configs[key].global_cues) == 2


def _ablation_args(tmp_path_factory, out, *extra):
    from synth_tree import SMALL_SETS, small_fpha_tree

    args = ["--root", str(small_fpha_tree(tmp_path_factory)), "--out", str(out), "--seeds", "0",
            "--settings", "none,text", "--epochs", "2", "--skin-tone-augment", "0.5", "--workers", "0", "--threads", "1",
            *extra]
    for s in SMALL_SETS:
        args += ["--set", s]
    return args


@pytest.fixture(scope="module")
def ablation_out(tmp_path_factory):
    """An ablation of HTT and FHTP, one seed each, trained one run after the other."""
    from click.testing import CliRunner

    from fhtp.train.ablation import main

    out = tmp_path_factory.mktemp("ablation")
    result = CliRunner().invoke(main, _ablation_args(tmp_path_factory, out))
    assert result.exit_code == 0, result.output
    return out


def test_the_ablation_trains_each_setting_and_writes_its_table(ablation_out):
    report = json.loads((ablation_out / "ablation.json").read_text(encoding="utf-8"))
    # --epochs alone keeps the tiny preset's share of single-frame epochs, as fhtp-train does.
    assert (report["train"]["epochs"], report["train"]["frame_epochs"]) == (2, 1)
    assert [row["setting"] for row in report["rows"]] == ["none", "text"]
    table = (ablation_out / "ablation.md").read_text(encoding="utf-8")
    assert "1 single-frame + 1 clip epochs, lr 0.002" in table.splitlines()[0]
    assert "skin re-colouring on 0.5 of the training clips" in table.splitlines()[0]
    # Every run trains with the re-colouring (the demo recipe's), as its own config records.
    for key in ("none", "text"):
        run_config = json.loads((ablation_out / "runs" / f"{key}-seed0" / "config.json").read_text(encoding="utf-8"))
        assert run_config["train"]["skin_tone_prob"] == 0.5
    assert any(line.startswith("| FHTP: hand-type text embedding") for line in table.splitlines())
    # Each run keeps its full test report, and the table breaks action accuracy down per action.
    metrics = json.loads((ablation_out / "runs" / "text-seed0" / "eval-test" / "metrics.json").read_text(encoding="utf-8"))
    assert set(report["per_action"]) == set(metrics["per_action"])
    action, row = next(iter(metrics["per_action"].items()))
    assert report["per_action"][action]["text"]["values"] == [row["action_video_acc"]]
    assert "| action | none | text |" in table


def test_runs_trained_at_once_in_their_own_processes_give_the_same_results(ablation_out, tmp_path_factory, tmp_path):
    from click.testing import CliRunner

    from fhtp.train.ablation import main

    result = CliRunner().invoke(main, _ablation_args(tmp_path_factory, tmp_path, "--jobs", "2"))
    assert result.exit_code == 0, result.output
    for key in ("none", "text"):
        alone, at_once = (json.loads((d / "runs" / f"{key}-seed0" / "result.json").read_text(encoding="utf-8"))
                          for d in (ablation_out, tmp_path))
        assert (at_once["best_epoch"], at_once["test"]) == (alone["best_epoch"], alone["test"])
    assert (tmp_path / "ablation.md").read_text(encoding="utf-8") == (ablation_out / "ablation.md").read_text(
        encoding="utf-8")
    assert "2 runs at once" in (tmp_path / "ablation.log").read_text(encoding="utf-8")


def test_a_run_whose_process_fails_is_named_after_the_others_finish(tmp_path, capfd):
    from dataclasses import asdict

    from fhtp.models.config import preset_config
    from fhtp.train.ablation import RunsFailed, run_in_processes
    from fhtp.train.experiment import DataSpec
    from fhtp.train.optim import train_preset

    empty = tmp_path / "no-tree"
    empty.mkdir()
    setup = {"model": preset_config("tiny").to_dict(), "train": train_preset("tiny").to_dict(),
             "spec": asdict(DataSpec(data="synth", root=str(empty))), "overrides": [], "threads": 1,
             "out": str(tmp_path / "out")}
    with pytest.raises(RunsFailed) as raised:
        run_in_processes([("none", 0), ("text", 1)], setup, jobs=2)
    assert "2 run(s) failed: none seed 0 (exit code 1), text seed 1 (exit code 1)" in str(raised.value)
    # Each process said why in one line, naming its run and the tree.
    err = capfd.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("fhtp-ablation: ")]
    assert len(lines) == 2 and all(str(empty) in line for line in lines), lines
    assert "Traceback" not in err
