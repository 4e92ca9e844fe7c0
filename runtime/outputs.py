"""Where one fhtp-run writes, decided and checked before the first frame.

The rule, so that a run never destroys anything:
  * --out must be a new or empty folder; the run writes OUT/results.jsonl as results are
    produced and OUT/summary.json at the end.
  * A folder that already holds files is refused unless --overwrite. With --overwrite the
    folder must hold only an earlier run's files (results.jsonl, summary.json and the
    annotated video that summary names): the new run then writes into a hidden sibling folder (.OUT.fhtp-run-XXXX) and
    that folder replaces OUT when the run ends (complete, stopped, interrupted or failed),
    so OUT always holds one whole run, never files of two. A run that is killed leaves
    OUT as it was, and its partial results in the sibling.
  * --video likewise: a new file, or with --overwrite an existing one replaced at the end.
  * No output may be the source, inside a source folder that would be replaced, or another
    output.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from .sinks import RESULTS_NAME, SUMMARY_NAME, OutputError, check_writable_dir, check_writable_file

RUN_FILES = (RESULTS_NAME, SUMMARY_NAME)
_PARTIAL = ".fhtp-run-"  # the infix of the hidden folder (or video) a replacing run writes first


def _same(a: Path, b: Path) -> bool:
    """The same file or folder (through links, including hard links), or the same path."""
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return a.resolve() == b.resolve()


def _inside(path: Path, folder: Path) -> bool:
    try:
        path.resolve().relative_to(folder.resolve())
        return True
    except ValueError:
        return False


def source_path(source: str | None) -> Path | None:
    """The file or folder a SOURCE names, when it names one that exists."""
    if source is None:
        return None
    path = Path(str(source))
    return path if path.exists() else None


@dataclass
class OutputPlan:
    """The outputs of one run. out_dir / video: what the user named; write_dir / video_write:
    where the run writes (the same, or hidden siblings that replace them at `finish`)."""

    out_dir: Path
    video: Path | None
    overwrite: bool
    write_dir: Path | None = None
    video_write: Path | None = None
    replaces_out: bool = False
    replaces_video: bool = False
    staged_dir: Path | None = None  # the hidden sibling this run wrote into, once `finish` moved it

    @property
    def results(self) -> Path:
        return (self.write_dir or self.out_dir) / RESULTS_NAME

    @property
    def summary(self) -> Path:
        return (self.write_dir or self.out_dir) / SUMMARY_NAME

    @classmethod
    def check(cls, out_dir: Path, video: Path | None, source: str | None, overwrite: bool) -> "OutputPlan":
        """Refuse (OutputError, one line) any output that would destroy something: the
        source, another output, a folder of other files, an earlier run without --overwrite."""
        out_dir, src = Path(out_dir), source_path(source)
        plan = cls(out_dir, None if video is None else Path(video), overwrite)
        if out_dir.exists() and not out_dir.is_dir():
            raise OutputError(f"{out_dir}: exists and is not a folder")
        entries = sorted(out_dir.iterdir()) if out_dir.is_dir() else []
        outputs = [out_dir / name for name in RUN_FILES]
        if src is not None:
            for out in outputs:
                if _same(src, out):
                    raise OutputError(f"{out}: is the SOURCE; choose another --out")
        if entries:
            if not overwrite:
                raise OutputError(f"{out_dir}: already holds files ({_names(entries)}); pass --overwrite to replace "
                                  f"an earlier run there, or choose another --out")
            mine = _earlier_run_files(out_dir)
            foreign = [e for e in entries if e.name not in mine or not e.is_file() or e.is_symlink()]
            if foreign:
                raise OutputError(f"{out_dir}: holds files fhtp-run does not write ({_names(foreign)}); refusing "
                                  f"to replace it even with --overwrite; choose another --out")
            if src is not None and _inside(src, out_dir):
                raise OutputError(f"{out_dir}: holds the SOURCE {source}, and --overwrite would replace the folder; "
                                  f"choose another --out")
            plan.replaces_out = True
        if plan.video is not None:
            v = plan.video
            if v.is_dir():
                raise OutputError(f"--video {v}: is a folder, expected a file name")
            if src is not None and _same(v, src):
                raise OutputError(f"--video {v}: is the SOURCE; refusing to overwrite the input")
            if any(_same(v, out) for out in outputs):
                raise OutputError(f"--video {v}: is also {v.name} of --out; choose another name")
            if not _inside(v, out_dir) or not plan.replaces_out:
                if v.exists() and not overwrite:
                    raise OutputError(f"--video {v}: exists; pass --overwrite to replace it, or choose another name")
                plan.replaces_video = v.exists() and not _inside(v, out_dir)
        return plan

    def start(self, log=lambda message: None) -> "OutputPlan":
        """Create the folders the run writes into (the video's first: a failure leaves nothing)."""
        if self.video is not None and not (self.replaces_out and _inside(self.video, self.out_dir)):
            check_writable_file(self.video)
        if self.replaces_out:
            check_writable_dir(self.out_dir.parent if str(self.out_dir.parent) else Path("."))
            try:
                self.write_dir = Path(tempfile.mkdtemp(prefix=f".{self.out_dir.name}{_PARTIAL}",
                                                       dir=self.out_dir.parent))
            except OSError as e:
                raise OutputError(f"{self.out_dir.parent}: cannot write ({e.strerror or e})") from None
            log(f"--overwrite: this run writes into {self.write_dir}, which replaces {self.out_dir} when it ends")
        else:
            check_writable_dir(self.out_dir)
            self.write_dir = self.out_dir
        if self.video is not None:
            if self.replaces_out and _inside(self.video, self.out_dir):
                self.video_write = self.write_dir / self.video.resolve().relative_to(self.out_dir.resolve())
                self.video_write.parent.mkdir(parents=True, exist_ok=True)
            else:
                self.video_write = (self.video.with_name(f".{self.video.stem}{_PARTIAL}{os.getpid()}{self.video.suffix}")
                                    if self.replaces_video else self.video)
        return self

    def abandon(self) -> None:
        """The run never started: remove what `start` created for it, if still empty."""
        for path in (self.write_dir if self.replaces_out else None, self.video_write if self.replaces_video else None):
            if path is not None:
                try:
                    path.rmdir() if path.is_dir() else path.unlink(missing_ok=True)
                except OSError:
                    pass

    def finish(self) -> None:
        """Move a replacing run's outputs into place (the earlier run's folder is removed only
        once the new one is in place). OutputError naming what could not be moved."""
        if self.replaces_video and self.video_write is not None and self.video_write.exists():
            try:
                os.replace(self.video_write, self.video)
            except OSError as e:
                raise OutputError(f"{self.video}: cannot replace it with {self.video_write} ({e.strerror or e})") from None
        if self.replaces_out and self.write_dir is not None:
            old = Path(tempfile.mkdtemp(prefix=f".{self.out_dir.name}.replaced-", dir=self.out_dir.parent))
            try:
                os.replace(self.out_dir, old / self.out_dir.name)
                os.replace(self.write_dir, self.out_dir)
            except OSError as e:
                raise OutputError(f"{self.out_dir}: cannot replace it with {self.write_dir}, where this run's results "
                                  f"are ({e.strerror or e})") from None
            shutil.rmtree(old, ignore_errors=True)
            self.staged_dir, self.write_dir = self.write_dir, self.out_dir
            if self.video_write is not None and _inside(self.video, self.out_dir):
                self.video_write = self.video

    def final(self, path: Path | None) -> Path | None:
        """Where a file this run wrote ends up after `finish`."""
        if path is None or self.write_dir is None or not self.replaces_out:
            return path
        for staged in (self.staged_dir, self.write_dir):
            if staged is not None and _inside(Path(path), staged):
                return self.out_dir / Path(path).relative_to(staged)
        return path


def _earlier_run_files(out_dir: Path) -> set[str]:
    """Names of the files an earlier fhtp-run wrote into out_dir: results.jsonl, summary.json
    and the annotated video its summary names (when that lies in out_dir)."""
    names = set(RUN_FILES)
    try:
        video = json.loads((out_dir / SUMMARY_NAME).read_text(encoding="utf-8"))["outputs"]["video"]
        if video and Path(video).resolve().parent == out_dir.resolve():
            names.add(Path(video).name)
    except (OSError, ValueError, KeyError, TypeError):
        pass
    return names


def _names(entries: list[Path], most: int = 3) -> str:
    names = [e.name for e in entries[:most]]
    return ", ".join(names) + (f" and {len(entries) - most} more" if len(entries) > most else "")
