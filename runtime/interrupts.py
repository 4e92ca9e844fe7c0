"""Ctrl-C and SIGTERM while a run streams: stop reading, finish what was sampled, keep everything.

Raising KeyboardInterrupt wherever the signal lands (in the middle of a graph call, of a
JSON line, of the summary) would lose work; instead the handler asks the run to stop,
and the run processes the frames already sampled (the last partial segment included)
before the summary is written. A second signal while frames are still being processed
stops at once (KeyboardInterrupt); one that arrives after the run has ended is only
recorded, so the command still exits 130.

A process started with SIGINT ignored (a background job of a non-interactive shell) keeps
ignoring it, as its caller asked; SIGTERM is always handled.
"""
from __future__ import annotations

import signal
import threading


class StopOnSignals:
    """Context manager around the streaming of `run` (an engine Run). `received` names the
    first signal that arrived (None if none did)."""

    def __init__(self, run):
        self.run = run
        self.received: str | None = None
        self._previous: dict[int, object] = {}

    def __enter__(self) -> "StopOnSignals":
        if threading.current_thread() is not threading.main_thread():
            return self  # only the main thread may set handlers; the caller's own apply
        for signum in (signal.SIGINT, signal.SIGTERM):
            if signum == signal.SIGINT and signal.getsignal(signum) is signal.SIG_IGN:
                continue
            self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        self._previous.clear()

    def _handle(self, signum, frame) -> None:
        first = self.received is None
        if first:
            self.received = signal.Signals(signum).name
        if self.run.status not in ("not started", "running"):
            return  # the run has ended: its results and summary are being written; keep them whole
        if first:
            self.run.stop("interrupted")
        else:
            raise KeyboardInterrupt
