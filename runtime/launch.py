"""The `fhtp-run` entry point: imports the command, then runs it.

Loading numpy, OpenCV and ONNX Runtime takes a second or so; a Ctrl-C in that second
would otherwise end in a KeyboardInterrupt traceback. This module imports nothing heavy
(the package's names load lazily), so it can answer with one line and exit 130.
"""
from __future__ import annotations

import sys

INTERRUPTED_WHILE_STARTING = "fhtp-run: interrupted while starting; nothing written"


def main() -> None:
    try:
        from .cli import main as command
    except KeyboardInterrupt:
        sys.stderr.write(INTERRUPTED_WHILE_STARTING + "\n")
        sys.exit(130)
    command()
