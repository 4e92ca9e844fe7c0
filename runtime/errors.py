"""One error convention for every fhtp command: `FhtpError` and `FhtpCommand`.

Every library error a user can fix (a missing or malformed file, a bad option value, a
bundle that does not match its hashes) subclasses `FhtpError`; its message is the one line
the user reads, naming the thing and saying what to do. Every CLI is an `FhtpCommand`,
which prints that line, a click usage error or an OS error as

    PROG: error: MESSAGE

on stderr, alone, and exits 2 for bad usage, 1 otherwise (130 when interrupted). A bug
(any other exception) still shows its traceback.

This module lives in runtime/ so that the torch-free side has it; everything may import it.
"""
from __future__ import annotations

import errno
import sys

import click

EXIT_ERROR = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
HELP_OPTIONS = {"help_option_names": ["-h", "--help"]}


class FhtpError(Exception):
    """Base of fhtp's user-facing errors: the message is one line that names the thing at fault."""

    exit_code = EXIT_ERROR


class FhtpUsageError(FhtpError):
    """Options that do not go together, found by library code: bad usage (exit 2) like click's own."""

    exit_code = EXIT_USAGE


def last_line(error: BaseException, limit: int = 300) -> str:
    """An engine's own error message as one line: its last (ONNX Runtime and OpenVINO put the
    cause last, after their stack of contexts), at most `limit` characters."""
    text = str(error).strip().splitlines()
    return text[-1][:limit] if text else type(error).__name__


def first_line(error: BaseException) -> str:
    """The error's message as one line (its type's name when it has none)."""
    text = str(error).strip()
    return text.splitlines()[0] if text else type(error).__name__


def os_error_line(error: OSError) -> str:
    """`FILE: not found` / `FILE: Permission denied`: an OSError as a user reads it."""
    if error.filename is None:
        return first_line(error)
    if isinstance(error, FileNotFoundError):
        return f"{error.filename}: not found"
    return f"{error.filename}: {error.strerror or first_line(error)}"


class FhtpCommand(click.Command):
    """A click command whose every user-facing failure is one stderr line and a documented exit code.

    `interrupted` is what a Ctrl-C outside the command's own handling says (after `PROG: `).
    Called with `standalone_mode=False` it behaves like a plain click command (errors propagate).
    """

    def __init__(self, *args, interrupted: str = "interrupted", **kwargs):
        kwargs["context_settings"] = {**HELP_OPTIONS, **(kwargs.get("context_settings") or {})}
        super().__init__(*args, **kwargs)
        self.interrupted = interrupted

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        try:
            result = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except FhtpError as e:
            self._exit_with(first_line(e), e.exit_code)
        except click.ClickException as e:  # UsageError and BadParameter carry exit code 2
            self._exit_with(first_line(click.ClickException(e.format_message())), e.exit_code)
        except (click.Abort, KeyboardInterrupt):
            click.echo(f"{self.name}: {self.interrupted}", err=True)
            sys.exit(EXIT_INTERRUPTED)
        except OSError as e:  # disk full, permissions, a file gone between check and use
            if e.errno == errno.EPIPE:  # stdout piped into `head`: nothing to tell anyone
                sys.exit(EXIT_ERROR)
            self._exit_with(os_error_line(e), EXIT_ERROR)
        sys.exit(result if isinstance(result, int) else 0)

    def _exit_with(self, message: str, exit_code: int):
        click.echo(f"{self.name}: error: {message}", err=True)
        sys.exit(exit_code)
