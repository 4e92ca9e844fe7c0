"""Hand-type labels per frame, in the two formats in use, mapped through the taxonomy.

1. FHTP's per-subject range CSV: one file per subject (and hand), `<subject>.csv` for
   one (right) hand or `<subject>_left.csv` / `<subject>_right.csv`. The header row
   names the sequences (columns); each row starts with the action (FPHA) or scene (H2O)
   and each cell lists ranges `start-end:type`, comma separated, e.g. `0-35:12,36-80:7`.
   A sequence is `<subject>/<row>/<column>`. A type is a name of the taxonomy (or an
   alias) or an integer id into the legend file `hand_type_names.txt` beside the CSVs
   (lines `id name`).
2. A plain per-sequence file `<sequence>/hand_type.txt` (one, right, hand) or
   `hand_type_left.txt` / `hand_type_right.txt`, with lines `start-end type name`.

Ranges are inclusive frame numbers of the dataset (FPHA: 0-based frame index; H2O: the
recording's frame number). Frames no range covers are unlabelled: -1, ignored by the
loss, never a class. Unknown type names and malformed lines are errors naming file:line.
"""
from __future__ import annotations

import csv
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fhtp.models.taxonomy import Taxonomy, TaxonomyError

from .sequences import DataError, DataGapWarning

LEGEND_FILE = "hand_type_names.txt"
PLAIN_NAMES = {"hand_type.txt": "right", "hand_type_left.txt": "left", "hand_type_right.txt": "right"}
_RANGE = re.compile(r"^\s*(\d+)\s*-\s*(\d+)\s*$")
_CSV_NAME = re.compile(r"^(.+?)(?:_(left|right))?\.csv$", re.IGNORECASE)


@dataclass
class HandTypeLabels:
    """{(sequence, hand): [(start, end, type index, "file:line")]} with lookups per frame."""

    taxonomy: Taxonomy
    ranges: dict = field(default_factory=dict)
    source: str = ""

    def add(self, sequence: str, hand: str, start: int, end: int, type_index: int, where: str) -> None:
        if end < start:
            raise DataError(f"{where}: range {start}-{end} ends before it starts")
        spans = self.ranges.setdefault((sequence, hand), [])
        for s, e, _, w in spans:
            if start <= e and s <= end:
                raise DataError(f"{where}: range {start}-{end} overlaps {s}-{e} ({w})")
        spans.append((start, end, type_index, where))

    def lookup(self, sequence: str, num_frames: int, hands: tuple[str, ...], frame_ids: np.ndarray | None = None,
               last_frame: int | None = None) -> np.ndarray:
        """(T, len(hands)) int64 type indices for the frames frame_ids (default 0..T-1), -1 where unlabelled.

        last_frame: the video's last frame number (default the last of frame_ids); a range
        running past it is a counted warning, its extra frames ignored.
        """
        ids = np.arange(num_frames) if frame_ids is None else np.asarray(frame_ids)
        last = int(ids.max()) if last_frame is None else int(last_frame)
        out = np.full((len(ids), len(hands)), -1, np.int64)
        for h, hand in enumerate(hands):
            for s, e, t, where in self.ranges.get((sequence, hand), []):
                if e > last:
                    warnings.warn(DataGapWarning(f"{where}: range {s}-{e} runs past the last frame {last} of {sequence}; "
                                                 "the extra frames are ignored"), stacklevel=2)
                out[(ids >= s) & (ids <= e), h] = t
        return out

    @property
    def sequences(self) -> set[str]:
        return {s for s, _ in self.ranges}


def read_hand_type_labels(path: str | Path, taxonomy: Taxonomy) -> HandTypeLabels:
    """Read a labels folder in either format (CSV files present: the range CSV format;
    otherwise the plain per-sequence files below it)."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: hand-type labels not found")
    if path.is_file():
        if path.suffix.lower() == ".csv":
            return _read_csvs([path], taxonomy, path.parent)
        raise DataError(f"{path}: hand-type labels must be a folder (of range CSVs or per-sequence files) or a .csv file")
    csvs = sorted(path.glob("*.csv"))
    if csvs:
        return _read_csvs(csvs, taxonomy, path)
    labels = HandTypeLabels(taxonomy, source=str(path))
    files = [p for name in PLAIN_NAMES for p in path.rglob(name)]
    if not files:
        raise DataError(f"{path}: no hand-type labels (neither *.csv files nor */hand_type*.txt files)")
    for f in sorted(files):
        seq = f.parent.relative_to(path).as_posix()
        hand = PLAIN_NAMES[f.name]
        for no, line in enumerate(f.read_text(encoding="utf-8", errors="replace").splitlines(), start=1):
            text = line.split("#", 1)[0].strip()
            if not text:
                continue
            rng, _, name = text.partition(" ")
            m = _RANGE.match(rng)
            if not m or not name.strip():
                raise DataError(f"{f}:{no}: expected 'start-end type name', got {line.strip()!r}")
            labels.add(seq, hand, int(m.group(1)), int(m.group(2)), _type_index(taxonomy, name.strip(), f"{f}:{no}"), f"{f}:{no}")
    return labels


def _type_index(taxonomy: Taxonomy, name: str, where: str) -> int:
    try:
        return taxonomy.index(name)
    except TaxonomyError:
        raise DataError(f"{where}: unknown hand type {name!r} (not a name or alias in taxonomy {taxonomy.name!r})") from None


def _read_legend(folder: Path, taxonomy: Taxonomy) -> dict[int, int] | None:
    path = folder / LEGEND_FILE
    if not path.is_file():
        return None
    legend = {}
    for no, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), start=1):
        text = line.strip()
        if not text:
            continue
        ident, _, name = text.partition(" ")
        if not ident.lstrip("-").isdigit() or not name.strip():
            raise DataError(f"{path}:{no}: expected 'id name', got {text!r}")
        legend[int(ident)] = _type_index(taxonomy, name.strip(), f"{path}:{no}")
    return legend


def _read_csvs(files: list[Path], taxonomy: Taxonomy, folder: Path) -> HandTypeLabels:
    legend = _read_legend(folder, taxonomy)
    labels = HandTypeLabels(taxonomy, source=str(folder))
    for f in files:
        m = _CSV_NAME.match(f.name)
        subject, hand = m.group(1), (m.group(2) or "right").lower()
        with open(f, newline="", encoding="utf-8", errors="replace") as fh:
            rows = list(csv.reader(fh))
        if not rows:
            raise DataError(f"{f}: empty hand-type CSV (expected a header row of sequence names)")
        header = [h.strip() for h in rows[0]]
        for no, row in enumerate(rows[1:], start=2):
            if not row or not any(c.strip() for c in row):
                continue
            if len(row) > len(header):
                raise DataError(f"{f}:{no}: {len(row)} cells but the header names {len(header) - 1} sequences")
            name = row[0].strip()
            for col, cell in enumerate(row[1:], start=1):
                cell = cell.strip()
                if not cell:
                    continue
                seq = f"{subject}/{name}/{header[col]}"
                where = f"{f}:{no}"
                for item in cell.split(","):
                    rng, sep, typ = item.partition(":")
                    mm = _RANGE.match(rng)
                    if not sep or not mm or not typ.strip():
                        raise DataError(f"{where}: cell for sequence {header[col]!r}: expected 'start-end:type', got {item.strip()!r}")
                    typ = typ.strip()
                    if typ.lstrip("-").isdigit():
                        if legend is None:
                            raise DataError(f"{where}: type id {typ} but {folder / LEGEND_FILE} (the id -> name legend) is missing")
                        if int(typ) not in legend:
                            raise DataError(f"{where}: unknown hand-type id {typ} (not in {folder / LEGEND_FILE})")
                        idx = legend[int(typ)]
                    else:
                        idx = _type_index(taxonomy, typ, where)
                    labels.add(seq, hand, int(mm.group(1)), int(mm.group(2)), idx, where)
    return labels


# ---------------------------------------------------------------- writing (the generator uses these)
def runs(types: list[str]) -> list[tuple[int, int, str]]:
    """Consecutive runs of equal names as inclusive (start, end, name); None entries are skipped."""
    out: list[tuple[int, int, str]] = []
    for i, t in enumerate(types):
        if t is None:
            continue
        if out and out[-1][2] == t and out[-1][1] == i - 1:
            out[-1] = (out[-1][0], i, t)
        else:
            out.append((i, i, t))
    return out


def write_plain(path: Path, types: list[str | None], first_frame: int = 0) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [f"{s + first_frame}-{e + first_frame} {t}" for s, e, t in runs(types)]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def write_range_csvs(folder: Path, cells: dict[tuple[str, str], dict[tuple[str, str], list[tuple[int, int, int]]]],
                     legend: list[str]) -> None:
    """cells: {(subject, hand suffix "" | "left" | "right"): {(row, column): [(start, end, type id)]}}."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / LEGEND_FILE).write_text("".join(f"{i} {n}\n" for i, n in enumerate(legend)), encoding="utf-8")
    for (subject, hand), table in sorted(cells.items()):
        rows = sorted({r for r, _ in table})
        cols = sorted({c for _, c in table}, key=lambda c: (len(c), c))
        name = f"{subject}{'_' + hand if hand else ''}.csv"
        with open(folder / name, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh, lineterminator="\n")
            w.writerow(["action", *cols])
            for r in rows:
                w.writerow([r, *(",".join(f"{s}-{e}:{t}" for s, e, t in table.get((r, c), [])) for c in cols)])
