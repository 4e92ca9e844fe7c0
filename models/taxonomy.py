"""The functional hand-type taxonomy: names, one-line descriptions and the hierarchy.

The default list (`hand_types.json` beside this file) is reconstructed, see its `note`.
A user's own file of the same shape can replace it everywhere a taxonomy is taken.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from fhtp.runtime.errors import FhtpError

DEFAULT_TAXONOMY_PATH = Path(__file__).with_name("hand_types.json")


class TaxonomyError(FhtpError, ValueError):
    """A taxonomy file is unreadable or malformed, or a hand-type name is unknown."""


# The hand type that stands for "this hand is not in view" (the paper's first type).
INVISIBLE = "Invisible"


@dataclass(frozen=True)
class HandType:
    name: str
    path: tuple[str, ...]  # e.g. ("Interaction", "Grasp", "Power", "Prismatic")
    description: str
    dynamic: bool = False  # a joint-angle trajectory (True) rather than a static template
    aliases: tuple[str, ...] = ()


@dataclass(frozen=True)
class Taxonomy:
    name: str
    types: tuple[HandType, ...]
    hierarchy: dict = field(default_factory=dict, compare=False, hash=False)
    note: str = ""

    @property
    def names(self) -> list[str]:
        return [t.name for t in self.types]

    def __len__(self) -> int:
        return len(self.types)

    def index(self, name: str) -> int:
        """Index of a hand type by its name or one of its aliases (case-insensitive)."""
        key = _normalise(name)
        for i, t in enumerate(self.types):
            if key == _normalise(t.name) or key in (_normalise(a) for a in t.aliases):
                return i
        raise TaxonomyError(f"unknown hand type {name!r} (taxonomy {self.name!r} has {len(self)} types)")

    def get(self, name: str) -> HandType:
        return self.types[self.index(name)]

    @property
    def invisible_index(self) -> int | None:
        """Index of the type that stands for 'no hand visible', if the taxonomy has one."""
        try:
            return self.index(INVISIBLE)
        except TaxonomyError:
            return None

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "note": self.note,
            "hierarchy": self.hierarchy,
            "types": [
                {"name": t.name, "path": list(t.path), "dynamic": t.dynamic,
                 "aliases": list(t.aliases), "description": t.description}
                for t in self.types
            ],
        }

    @classmethod
    def from_dict(cls, data: dict, source: str = "<dict>") -> "Taxonomy":
        try:
            raw_types = data["types"]
            types = tuple(
                HandType(
                    name=str(t["name"]),
                    path=tuple(str(p) for p in t.get("path", ())),
                    description=str(t.get("description", "")),
                    dynamic=bool(t.get("dynamic", False)),
                    aliases=tuple(str(a) for a in t.get("aliases", ())),
                )
                for t in raw_types
            )
        except (KeyError, TypeError) as e:
            raise TaxonomyError(f"{source}: malformed taxonomy, each type needs a 'name' ({e})") from None
        if not types:
            raise TaxonomyError(f"{source}: taxonomy lists no hand types")
        seen: dict[str, str] = {}
        for t in types:
            for label in (t.name, *t.aliases):
                key = _normalise(label)
                if key in seen:
                    raise TaxonomyError(f"{source}: hand-type name {label!r} is used twice ({seen[key]!r}, {t.name!r})")
                seen[key] = t.name
        return cls(name=str(data.get("name", Path(source).stem)), types=types,
                   hierarchy=data.get("hierarchy", {}), note=str(data.get("note", "")))


def load_taxonomy(path: str | Path | None = None) -> Taxonomy:
    """Load a taxonomy file; None gives the default reconstructed 31-type list."""
    path = Path(path) if path is not None else DEFAULT_TAXONOMY_PATH
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise TaxonomyError(f"{path}: taxonomy file not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise TaxonomyError(f"{path}: not a readable JSON taxonomy ({e})") from None
    if not isinstance(data, dict):
        raise TaxonomyError(f"{path}: a taxonomy file must be a JSON object with a 'types' list")
    return Taxonomy.from_dict(data, source=str(path))


def _normalise(name: str) -> str:
    return " ".join(name.replace("_", " ").replace("-", " ").lower().split())
