"""python -m fhtp.benchmarks.train_throughput: its rows and its input-size option."""
import json

from click.testing import CliRunner

from fhtp.benchmarks.train_throughput import main
from fhtp.models.config import preset_config


def test_default_input_is_the_tiny_presets_and_the_row_reports_frames_per_second(tmp_path):
    out = tmp_path / "rows.json"
    result = CliRunner().invoke(main, ["--backbones", "mobilenetv3_small_050", "--settings", "fp32", "--clips", "1",
                                       "--steps", "1", "--threads", "1", "--out", str(out)])
    assert result.exit_code == 0, result.output
    tiny = preset_config("tiny")
    (row,) = json.loads(out.read_text())["rows"]
    assert row["input_size"] == f"{tiny.input_width}x{tiny.input_height}"
    assert row["batch"] == f"1x{tiny.clip_length}"
    assert row["train_frames_per_s"] > 0 and 0 < row["share_of_limit"] < 1


def test_a_malformed_size_is_a_one_line_error_naming_the_option():
    result = CliRunner().invoke(main, ["--size", "256by144"])
    assert result.exit_code == 2
    assert "--size" in result.output and "expected WxH" in result.output
    assert "Traceback" not in result.output


def test_bf16_settings_are_skipped_with_a_notice_on_a_cpu_without_bf16(monkeypatch, tmp_path):
    import fhtp.train.loop

    monkeypatch.setattr(fhtp.train.loop, "cpu_has_bf16", lambda: False)
    out = tmp_path / "rows.json"
    args = ["--backbones", "mobilenetv3_small_050", "--clips", "1", "--steps", "1", "--threads", "1"]
    result = CliRunner().invoke(main, [*args, "--settings", "bf16-cl,fp32", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "no bfloat16 instructions" in result.output and "skipping bf16-cl" in result.output
    report = json.loads(out.read_text())
    assert [r["setting"] for r in report["rows"]] == ["fp32"] and list(report["limits_gflops"]) == ["fp32"]

    only_bf16 = CliRunner().invoke(main, [*args, "--settings", "bf16-cl"])
    assert only_bf16.exit_code == 2 and "--settings" in only_bf16.output and "Traceback" not in only_bf16.output
