"""Action and object names for an imported checkpoint, from a few simple file formats.

--labels FILE is one of
  JSON          {"actions": [...], "objects": [...]}  (names in index order)
  FPHA's own    action_object_info.txt: a header line, then per action
                `action_id action_name object_name object_pose scenario`; actions and
                objects are indexed in order of first appearance, as the official FPHA loader does
  a name list   one class per line, `NAME` or `INDEX NAME` (blank lines and `#` comments
                skipped); with indices, a class `background` at index 0 is dropped, as the
                official H2O loader does with H2O's lists (`0 background`, `1 grab book`, ...)
A name list gives the actions only; the objects then come from --object-labels FILE (a name
list too).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from fhtp.runtime.errors import FhtpError


class LabelFileError(FhtpError, ValueError):
    """A label file is missing or malformed; the message names the file and the line."""


@dataclass(frozen=True)
class LabelNames:
    actions: list[str]
    objects: list[str] | None  # None: the file gives no objects (a name list)
    format: str  # json | fpha-action-object-info | name-list


def _read_text(path: Path, option: str) -> str:
    if not path.exists():
        raise LabelFileError(f"{option} {path}: file not found")
    if path.is_dir():
        raise LabelFileError(f"{option} {path}: is a folder, not a label file")
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise LabelFileError(f"{option} {path}: not a readable UTF-8 text file ({e})") from None


def read_label_file(path: str | Path, option: str = "--labels") -> LabelNames:
    """Actions (and objects where the format has them) from one of the formats above."""
    path = Path(path)
    text = _read_text(path, option)
    if text.lstrip().startswith("{"):
        return _read_json(text, path, option)
    lines = [line.strip() for line in text.splitlines()]
    rows = [line.split() for line in lines if line and not line.startswith("#")]
    body = rows[1:] if rows and not rows[0][0].isdigit() else rows  # FPHA's file starts with a header line
    if body and all(len(r) == 5 and r[0].isdigit() and r[3].isdigit() for r in body):
        return _read_fpha(body, path, option)
    return LabelNames(read_name_list_rows(rows, path, option), None, "name-list")


def read_name_list(path: str | Path, option: str = "--object-labels") -> list[str]:
    path = Path(path)
    text = _read_text(path, option)
    rows = [line.split() for line in (s.strip() for s in text.splitlines()) if line and not line.startswith("#")]
    return read_name_list_rows(rows, path, option)


def read_name_list_rows(rows: list[list[str]], path: Path, option: str) -> list[str]:
    if not rows:
        raise LabelFileError(f"{option} {path}: lists no names")
    indexed = all(len(r) >= 2 and r[0].isdigit() for r in rows)
    if not indexed:
        return [" ".join(r) for r in rows]
    by_index: dict[int, str] = {}
    for r in rows:
        i = int(r[0])
        if i in by_index:
            raise LabelFileError(f"{option} {path}: index {i} is used twice")
        by_index[i] = " ".join(r[1:])
    if by_index.get(0, "").lower() == "background":
        del by_index[0]
    first = min(by_index)
    if sorted(by_index) != list(range(first, first + len(by_index))):
        raise LabelFileError(f"{option} {path}: indices are not consecutive ({sorted(by_index)[:8]} ...)")
    return [by_index[i] for i in sorted(by_index)]


def _read_json(text: str, path: Path, option: str) -> LabelNames:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise LabelFileError(f"{option} {path}: not valid JSON ({e})") from None
    unknown = sorted(set(data) - {"actions", "objects"})
    if unknown:
        raise LabelFileError(f"{option} {path}: unknown key(s) {', '.join(unknown)}; a label file has actions and objects")
    names = {}
    for key in ("actions", "objects"):
        value = data.get(key)
        if not isinstance(value, list) or not value or not all(isinstance(v, str) and v.strip() for v in value):
            raise LabelFileError(f"{option} {path}: '{key}' must be a non-empty list of names")
        names[key] = [v.strip() for v in value]
    return LabelNames(names["actions"], names["objects"], "json")


def _read_fpha(rows: list[list[str]], path: Path, option: str) -> LabelNames:
    # The official loader indexes actions and objects by order of first appearance
    # (it re-numbers the actions with enumerate over its dict), not by the id column.
    actions: list[str] = []
    objects: list[str] = []
    for _action_id, action, obj, _pose, _scenario in rows:
        if action not in actions:
            actions.append(action)
        if obj not in objects:
            objects.append(obj)
    return LabelNames(actions, objects, "fpha-action-object-info")
