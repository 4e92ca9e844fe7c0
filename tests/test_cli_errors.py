"""Every fhtp command fails the same way: one line `PROG: error: ...` on stderr, nothing on
stdout, exit 2 for bad usage and 1 otherwise (README, command reference)."""
from __future__ import annotations

from importlib.metadata import entry_points

import pytest
from click.testing import CliRunner

from fhtp.runtime.errors import EXIT_ERROR, EXIT_USAGE, FhtpCommand

COMMANDS = {e.name: e for e in entry_points(group="console_scripts") if e.value.startswith("fhtp.")}


def missing_file_args(name, tmp):
    """Each command's main input, named but absent (fhtp-synth reads no file: its --out lies under a file)."""
    absent = tmp / "absent"
    if name == "fhtp-synth":
        (tmp / "a_file").write_text("")
        return ["--format", "fpha", "--out", tmp / "a_file" / "absent", "--quiet"], tmp / "a_file"
    labels = tmp / "labels.json"
    labels.write_text('{"actions": ["a"], "objects": ["o"]}')
    return {
        "fhtp-run": [absent / "clip.mp4", "--out", tmp / "out", "--quiet"],
        "fhtp-import": [absent / "model.pth.tar", "--dataset", "fpha", "--labels", labels, "--out", tmp / "out"],
        "fhtp-train": ["--resume", "--out", absent],
        "fhtp-eval": [absent / "best.safetensors", "--data", "synth", "--root", tmp],
        "fhtp-export": [absent / "best.safetensors", "--out", tmp / "bundle"],
        "fhtp-bench": ["--model", absent, "--out", tmp / "bench", "--quick"],
    }[name], absent


def command(name):
    """The click command behind an entry point. fhtp-run's entry point is a thin launcher
    (runtime/launch.py: a Ctrl-C while the heavy imports load is one line) around
    fhtp.runtime.cli:main."""
    loaded = COMMANDS[name].load()
    if name == "fhtp-run" and COMMANDS[name].value == "fhtp.runtime.launch:main":
        from fhtp.runtime.cli import main

        return main
    return loaded


def invoke(name, args):
    return CliRunner().invoke(command(name), [str(a) for a in args])


def assert_one_error_line(result, name, code, needle):
    assert result.exit_code == code, result.output
    assert result.stdout == "", result.stdout
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{name}: error: "), result.stderr
    assert needle in lines[0]


def test_the_seven_documented_commands_are_installed():
    assert sorted(COMMANDS) == ["fhtp-bench", "fhtp-eval", "fhtp-export", "fhtp-import", "fhtp-run", "fhtp-synth",
                                "fhtp-train"]


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_command_uses_the_one_line_command_class(name):
    cmd = command(name)
    assert isinstance(cmd, FhtpCommand) and cmd.name == name


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_an_unknown_option_is_one_line_and_exit_2(name):
    assert_one_error_line(invoke(name, ["--no-such-option"]), name, EXIT_USAGE, "--no-such-option")


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_a_missing_input_file_is_one_line_naming_it_and_exit_1(name, tmp_path):
    args, path = missing_file_args(name, tmp_path)
    assert_one_error_line(invoke(name, args), name, EXIT_ERROR, str(path))
