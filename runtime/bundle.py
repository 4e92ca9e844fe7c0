"""The bundle: the graph contract and the manifest, shared by the exporter and the runtime.

A bundle is a folder with encoder.onnx, local.onnx, global.onnx (and *_int8.onnx when
quantized) and manifest.json. The graphs' names, dtypes and shapes (the contract) are
their `GraphSpec`s in graph_spec.py, re-exported here; this module resolves them against
a manifest.
"""
from __future__ import annotations

import hashlib
import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path, PureWindowsPath

from .errors import FhtpError
from .geometry import IntrinsicsError, intrinsics_from_dict
from .graph_spec import (ENCODER, GLOBAL, GRAPHS, GRAPHS_BY_NAME, LOCAL, GraphSpec,  # noqa: F401 (the contract, re-exported)
                         TensorSpec, graph_file)
from .skeleton import BONES, HAND_NAMES, JOINT_NAMES, JOINTS_PER_HAND

BUNDLE_FORMAT = "fhtp-bundle"
BUNDLE_FORMAT_VERSION = 1
MANIFEST_NAME = "manifest.json"
METADATA_KEY = "fhtp_manifest"  # the manifest (minus hashes) as JSON in each graph's metadata_props
# The initializer of local.onnx that holds the hand-type text table (T, E), read by a Gather
# on the argmax hand type (text-prior models only).
TEXT_TABLE_INITIALIZER = "hand_type_text_table"


PRECISIONS = ("fp32", "int8")


class BundleError(FhtpError, ValueError):
    """A bundle is missing, incomplete, of another format, or altered; the message names the file."""


# ---------------------------------------------------------------------------- manifest sections
# Each fact has one home: the segment length is stream.segment_length, the input size
# input.width/height, the class counts the label lists. Everything derived from them (the
# contract's shape symbols, `dims`) is computed on load, and every check of a manifest is
# here, in the `parse` of its section, naming the field at fault.

_REQUIRED = object()


def _kind(value) -> str:
    return "null" if value is None else type(value).__name__


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


class _Fields:
    """One JSON object of a manifest, read field by field; a bad value raises BundleError
    `SOURCE: SECTION.KEY PROBLEM`."""

    def __init__(self, data, path: str, source: str):
        self.path, self.source = path, source
        if not isinstance(data, dict):
            self.fail(None, f"must be a JSON object, got {_kind(data)}")
        self.data = data

    def name(self, key: str | None) -> str:
        return self.path if key is None else f"{self.path}.{key}" if self.path else key

    def fail(self, key: str | None, problem: str):
        raise BundleError(f"{self.source}: {self.name(key)} {problem}")

    def get(self, key: str, default=_REQUIRED):
        if key in self.data:
            return self.data[key]
        if default is _REQUIRED:
            self.fail(key, "is missing")
        return default

    def integer(self, key: str, minimum: int = 1, default=_REQUIRED) -> int:
        value = self.get(key, default)
        if not _is_int(value) or value < minimum:
            self.fail(key, f"must be a whole number >= {minimum}, got {value!r}")
        return int(value)

    def choice(self, key: str, choices: tuple[str, ...], default=_REQUIRED) -> str:
        value = self.get(key, default)
        if value not in choices:
            self.fail(key, f"must be {' or '.join(map(repr, choices))}, got {value!r}")
        return value

    def text(self, key: str, default=_REQUIRED) -> str | None:
        value = self.get(key, default)
        if value is not None and not isinstance(value, str):
            self.fail(key, f"must be a string, got {_kind(value)}")
        return value

    def names(self, key: str, minimum: int = 1, default=_REQUIRED) -> tuple[str, ...]:
        value = self.get(key, default)
        if not isinstance(value, (list, tuple)) or not all(isinstance(s, str) and s.strip() for s in value):
            self.fail(key, f"must be a list of non-empty names, got {_kind(value)}")
        if len(value) < minimum:
            self.fail(key, f"must list at least {minimum} name{'s' if minimum > 1 else ''}")
        return tuple(value)

    def numbers(self, key: str, default=_REQUIRED) -> tuple[float, ...] | None:
        value = self.get(key, default)
        if value is None:
            return None
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                           and math.isfinite(v) for v in value):
            self.fail(key, f"must be a list of finite numbers, got {value!r}")
        return tuple(float(v) for v in value)

    def record(self, key: str, default=_REQUIRED) -> dict:
        value = self.get(key, default)
        if not isinstance(value, dict):
            self.fail(key, f"must be a JSON object, got {_kind(value)}")
        return value


def _plain(value):
    """A section as JSON-native data: dataclasses and tuples become dicts and lists (deep copies)."""
    if hasattr(value, "__dataclass_fields__"):
        return {k: _plain(getattr(value, k)) for k in value.__dataclass_fields__}
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


COLOR_ORDERS = ("RGB", "BGR")


@dataclass(frozen=True)
class InputSpec:
    """The encoder's image input ("input"): width x height pixels in color_order, NHWC
    uint8. Normalisation happens inside the graph; mean and std are recorded for reference."""

    width: int
    height: int
    color_order: str = "RGB"
    layout: str = "NHWC"
    dtype: str = "uint8"
    mean: tuple[float, ...] | None = None
    std: tuple[float, ...] | None = None
    normalisation: str | None = None

    @property
    def size(self) -> tuple[int, int]:
        """(width, height)."""
        return self.width, self.height

    @classmethod
    def parse(cls, data, source: str) -> "InputSpec":
        f = _Fields(data, "input", source)
        return cls(f.integer("width"), f.integer("height"), f.choice("color_order", COLOR_ORDERS, "RGB"),
                   f.choice("layout", ("NHWC",), "NHWC"), f.choice("dtype", ("uint8",), "uint8"),
                   f.numbers("mean", None), f.numbers("std", None), f.text("normalisation", None))

    def to_dict(self) -> dict:
        return _plain(self)


@dataclass(frozen=True)
class StreamSpec:
    """How frames become segments and clips ("stream"): every spacing-th frame is sampled,
    k = segment_length sampled frames make a local step, K = clip_length the global window."""

    spacing: int
    segment_length: int
    clip_length: int

    @classmethod
    def parse(cls, data, source: str) -> "StreamSpec":
        f = _Fields(data, "stream", source)
        spec = cls(f.integer("spacing"), f.integer("segment_length"), f.integer("clip_length"))
        if spec.clip_length % spec.segment_length:  # the token ring keeps whole segments
            f.fail("clip_length", f"must be a multiple of stream.segment_length ({spec.segment_length}), "
                                  f"got {spec.clip_length}")
        return spec

    def to_dict(self) -> dict:
        return _plain(self)


@dataclass(frozen=True)
class HandsSpec:
    """The hands a model sees ("hands"): their names in output order (left first with two),
    which of them get a hand type, and the skeleton of each (21 joints)."""

    num_hands: int
    hand_names: tuple[str, ...]
    typed_hands: tuple[str, ...]
    joints_per_hand: int = JOINTS_PER_HAND
    joint_names: tuple[str, ...] = JOINT_NAMES
    bones: tuple[tuple[int, int], ...] = BONES

    @property
    def num_joints(self) -> int:
        """J: joints over all hands."""
        return self.num_hands * self.joints_per_hand

    @classmethod
    def parse(cls, data, source: str, typed_count: int | None = None) -> "HandsSpec":
        """typed_count: how many hands are typed when the section does not list typed_hands
        (manifests that predate it: the last ones)."""
        f = _Fields(data, "hands", source)
        n = f.integer("num_hands")
        if n not in HAND_NAMES:
            f.fail("num_hands", f"must be 1 or 2, got {n}")
        names = f.names("hand_names", default=list(HAND_NAMES[n]))
        if len(names) != n or len(set(names)) != n:
            f.fail("hand_names", f"must name each of the {n} hand(s) once (hands.num_hands is {n}), got {list(names)}")
        first_typed = 0 if typed_count is None else n - min(n, typed_count)
        typed = f.names("typed_hands", minimum=0, default=list(names[first_typed:]))
        if any(t not in names for t in typed) or len(set(typed)) != len(typed):
            f.fail("typed_hands", f"must be among hands.hand_names {list(names)}, got {list(typed)}")
        joints = f.integer("joints_per_hand", default=JOINTS_PER_HAND)
        if joints != JOINTS_PER_HAND:
            f.fail("joints_per_hand", f"must be {JOINTS_PER_HAND} (the runtime's skeleton), got {joints}")
        joint_names = f.names("joint_names", default=list(JOINT_NAMES))
        if len(joint_names) != joints:
            f.fail("joint_names", f"must list {joints} names, got {len(joint_names)}")
        bones = f.get("bones", [list(b) for b in BONES])
        if not isinstance(bones, (list, tuple)) or not all(
                isinstance(b, (list, tuple)) and len(b) == 2 and all(_is_int(j) and 0 <= j < joints for j in b)
                for b in bones):
            f.fail("bones", f"must be a list of [parent, child] joint indices below {joints}")
        return cls(n, names, typed, joints, joint_names, tuple((int(a), int(b)) for a, b in bones))

    def to_dict(self) -> dict:
        return _plain(self)


@dataclass(frozen=True)
class LabelSpec:
    """Class names, index-aligned with the graph outputs ("labels"): A actions, O objects,
    T hand types."""

    actions: tuple[str, ...]
    objects: tuple[str, ...]
    hand_types: tuple[str, ...]

    @classmethod
    def parse(cls, data, source: str) -> "LabelSpec":
        f = _Fields(data, "labels", source)
        return cls(f.names("actions"), f.names("objects"), f.names("hand_types", minimum=0))

    def to_dict(self) -> dict:
        return _plain(self)


_SHA256 = re.compile(r"[0-9a-f]{64}")


@dataclass(frozen=True)
class BundleFiles(Mapping):
    """File name -> SHA-256 hex of every file of the bundle ("files"). Names are plain file
    names inside the bundle folder; anything else is refused before it is read."""

    hashes: dict = field(default_factory=dict)

    def __getitem__(self, name: str) -> str:
        return self.hashes[name]

    def __iter__(self):
        return iter(self.hashes)

    def __len__(self) -> int:
        return len(self.hashes)

    @classmethod
    def parse(cls, data, source: str) -> "BundleFiles":
        f = _Fields(data, "files", source)
        for name, digest in f.data.items():
            if not is_plain_file_name(name):
                f.fail(None, f"entry {name!r} does not name a file inside the bundle folder")
            if not isinstance(digest, str) or not _SHA256.fullmatch(digest):
                f.fail(name, f"must be a SHA-256 hex digest, got {digest!r}")
        return cls(dict(f.data))

    def to_dict(self) -> dict:
        return dict(self.hashes)


def is_plain_file_name(name) -> bool:
    """A name of a file directly in a folder: no separators, no '..', nothing absolute."""
    return (isinstance(name, str) and name not in ("", ".", "..") and not any(c in name for c in "/\\\0")
            and not PureWindowsPath(name).drive)


# The manifest field each contract symbol comes from (named in errors).
SYMBOL_SOURCES = {"C": "dims.C", "D": "dims.D", "J": "hands.num_hands", "Hn": "hands.typed_hands",
                  "T": "labels.hand_types", "O": "labels.objects", "A": "labels.actions", "k": "stream.segment_length",
                  "K": "stream.clip_length", "H": "input.height", "W": "input.width"}


@dataclass
class Manifest:
    """Everything a consumer needs besides the graphs. Stored as manifest.json.

    input, stream, hands, labels and files are typed, validated sections. `dims` (the
    contract's shape symbols) is derived from them; only the graph widths C and D
    (feature_width, token_width) are stored there first. The records (config, taxonomy,
    parity, quantization, cost, versions) are what the exporter measured or used; the
    loader checks that config agrees with the sections."""

    config: dict  # the full FHTPConfig as a dict
    labels: LabelSpec
    taxonomy: dict  # the hand-type taxonomy (names, hierarchy, descriptions)
    input: InputSpec
    stream: StreamSpec
    hands: HandsSpec
    default_intrinsics: dict  # {"fx", "fy", "cx", "cy", "width", "height"}: at that source resolution
    text_table: dict  # {"source", "rows", "dim", "prompt", "encoder", "initializer"}
    feature_width: int  # C, the encoder's feature (dims.C in the file)
    token_width: int  # D, the local graph's token (dims.D in the file)
    precisions: list[str] = field(default_factory=lambda: ["fp32"])
    files: BundleFiles = field(default_factory=BundleFiles)
    parity: dict = field(default_factory=dict)  # figures measured at export
    quantization: dict = field(default_factory=dict)  # INT8 agreement figures
    engines: dict = field(default_factory=dict)  # per engine beside ORT (openvino): agreement per precision
    cost: dict = field(default_factory=dict)  # per-graph FLOPs/OPs and parameter counts
    versions: dict = field(default_factory=dict)  # package versions that made the bundle
    created: str = ""
    format: str = BUNDLE_FORMAT
    format_version: int = BUNDLE_FORMAT_VERSION

    @property
    def has_hand_type(self) -> bool:
        return self.config.get("hand_type_feature", "none") != "none"

    @property
    def dims(self) -> dict[str, int]:
        """The contract's shape symbols, each from its one source (SYMBOL_SOURCES)."""
        return {"C": self.feature_width, "D": self.token_width, "J": self.hands.num_joints,
                "Hn": len(self.hands.typed_hands), "T": len(self.labels.hand_types), "O": len(self.labels.objects),
                "A": len(self.labels.actions), "k": self.stream.segment_length, "K": self.stream.clip_length,
                "H": self.input.height, "W": self.input.width}

    def graph_files(self, precision: str) -> tuple[str, ...]:
        """The files a run at `precision` reads, one per graph."""
        return tuple(graph_file(g.name, precision) for g in GRAPHS)

    def to_dict(self) -> dict:
        """The manifest as JSON data; dims is written too, for readers of the file."""
        return _plain({"config": self.config, "labels": self.labels, "taxonomy": self.taxonomy, "input": self.input,
                       "stream": self.stream, "hands": self.hands, "default_intrinsics": self.default_intrinsics,
                       "text_table": self.text_table, "dims": self.dims, "precisions": self.precisions,
                       "files": self.files.to_dict(), "parity": self.parity, "quantization": self.quantization,
                       "engines": self.engines,
                       "cost": self.cost, "versions": self.versions, "created": self.created, "format": self.format,
                       "format_version": self.format_version})

    def metadata_json(self) -> str:
        """The manifest without file hashes (a graph cannot hold its own hash)."""
        d = self.to_dict()
        d.pop("files", None)
        return json.dumps(d, sort_keys=True)

    @classmethod
    def from_dict(cls, data, source: str = MANIFEST_NAME, with_files: bool = True) -> "Manifest":
        """Parse and validate manifest data; BundleError `SOURCE: FIELD PROBLEM` at the first bad
        field. with_files=False: a graph's embedded copy, which holds no hashes."""
        if not isinstance(data, dict):
            raise BundleError(f"{source}: the manifest must be a JSON object")
        top = _Fields(data, "", source)
        if data.get("format") != BUNDLE_FORMAT:
            raise BundleError(f"{source}: not an fhtp bundle manifest (format {data.get('format')!r})")
        if data.get("format_version") != BUNDLE_FORMAT_VERSION:
            raise BundleError(f"{source}: bundle format version {data.get('format_version')!r}; this fhtp reads "
                              f"version {BUNDLE_FORMAT_VERSION} (re-export the model)")
        required = ("config", "labels", "input", "stream", "hands", "default_intrinsics") + (("files",) if with_files else ())
        missing = [k for k in required if k not in data]
        if missing:
            raise BundleError(f"{source}: manifest lacks {', '.join(missing)}")
        config = top.record("config")
        file_dims = top.record("dims", {})
        dims = _Fields(file_dims, "dims", source)
        width = config.get("d_model")
        feature_width = dims.integer("C", default=width)
        token_width = dims.integer("D", default=width)
        labels = LabelSpec.parse(data["labels"], source)
        typed = file_dims.get("Hn")
        hands = HandsSpec.parse(data["hands"], source, typed if _is_int(typed) else None)
        precisions = data.get("precisions", ["fp32"])
        if not isinstance(precisions, list) or not precisions or any(p not in PRECISIONS for p in precisions) \
                or len(set(precisions)) != len(precisions):
            top.fail("precisions", f"must list some of {', '.join(PRECISIONS)}, got {precisions!r}")
        text_table = top.record("text_table", {})
        _Fields(text_table, "text_table", source).text("source", None)
        manifest = cls(config=config, labels=labels, taxonomy=top.record("taxonomy", {}),
                       input=InputSpec.parse(data["input"], source), stream=StreamSpec.parse(data["stream"], source),
                       hands=hands, default_intrinsics=_default_intrinsics(data["default_intrinsics"], source),
                       text_table=text_table, feature_width=feature_width, token_width=token_width,
                       precisions=list(precisions),
                       files=BundleFiles.parse(data["files"], source) if with_files else BundleFiles(),
                       parity=top.record("parity", {}), quantization=top.record("quantization", {}),
                       engines=top.record("engines", {}),
                       cost=top.record("cost", {}), versions=top.record("versions", {}),
                       created=top.text("created", "") or "")
        manifest._check_agreement(file_dims, source)
        return manifest

    def _check_agreement(self, file_dims: dict, source: str) -> None:
        """The copies of section facts in dims and config must agree with the sections."""
        for symbol, value in self.dims.items():
            if symbol in file_dims and file_dims[symbol] != value:
                raise BundleError(f"{source}: dims.{symbol} is {file_dims[symbol]!r} but {SYMBOL_SOURCES[symbol]} "
                                  f"gives {value}; they must agree")
        in_sections = {"segment_length": ("stream.segment_length", self.stream.segment_length),
                       "clip_length": ("stream.clip_length", self.stream.clip_length),
                       "spacing": ("stream.spacing", self.stream.spacing),
                       "input_width": ("input.width", self.input.width),
                       "input_height": ("input.height", self.input.height),
                       "color_order": ("input.color_order", self.input.color_order),
                       "num_hands": ("hands.num_hands", self.hands.num_hands),
                       "num_actions": ("labels.actions", len(self.labels.actions)),
                       "num_objects": ("labels.objects", len(self.labels.objects)),
                       "num_hand_types": ("labels.hand_types", len(self.labels.hand_types))}
        for key, (where, value) in in_sections.items():
            if key in self.config and self.config[key] != value:
                raise BundleError(f"{source}: config.{key} is {self.config[key]!r} but {where} gives {value!r}; "
                                  f"they must agree")

    def require_precision(self, precision: str, folder: str | Path) -> None:
        if precision not in self.precisions:
            raise BundleError(f"{folder}: bundle has no {precision} graphs (it has {', '.join(self.precisions)})")

    def check_same_facts(self, other: "Manifest", source: str, other_name: str) -> None:
        """Refuse when `other` (a graph's embedded copy) differs from this manifest in any
        field but the hashes; the message names the first field that differs."""
        mine, theirs = self.to_dict(), other.to_dict()
        mine.pop("files"), theirs.pop("files")
        where = _first_difference(mine, theirs)
        if where is not None:
            raise BundleError(f"{source}: {where} differs from the manifest inside {other_name} (manifest.json was "
                              f"changed after export; restore it or re-export the model)")

    def resolve_shape(self, spec: TensorSpec, **free: int) -> tuple[int | str, ...]:
        """Concrete shape of a contract tensor; symbols not fixed by the manifest stay strings
        unless given in `free` (e.g. N=4)."""
        dims = {**self.dims, **free}
        return tuple(int(s) if s.isdigit() else dims.get(s, s) for s in spec.shape)

    def check_graph_shapes(self, spec: GraphSpec, path: str | Path, shapes: dict[str, list]) -> None:
        """The static sizes of a loaded graph's tensors (name -> shape, as the engine reports
        it; symbolic axes as strings or None) against the manifest: each mismatch names the
        manifest field it comes from."""
        for t in spec.inputs + spec.outputs:
            got = shapes.get(t.name)
            if got is None or len(got) != len(t.shape):
                continue  # absent optional outputs and ranks are the contract check's business
            for symbol, size in zip(t.shape, got):
                if symbol in SYMBOL_SOURCES and _is_int(size) and size != self.dims[symbol]:
                    raise BundleError(f"{manifest_source(path)}: {SYMBOL_SOURCES[symbol]} gives {symbol}="
                                      f"{self.dims[symbol]}, but {Path(path).name} has {size} there ({t.name} "
                                      f"{list(got)}); the manifest does not belong to this graph")


def _default_intrinsics(data, source: str) -> dict:
    if not isinstance(data, dict):
        raise BundleError(f"{source}: default_intrinsics must be a JSON object, got {_kind(data)}")
    try:
        return intrinsics_from_dict(data, f"{source}: default_intrinsics").to_dict()
    except IntrinsicsError as e:
        raise BundleError(str(e)) from None


def _first_difference(a, b, path: str = "") -> str | None:
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            where = _first_difference(a.get(key), b.get(key), f"{path}.{key}" if path else key)
            if where is not None:
                return where
        return None
    return None if a == b else (path or "the manifest")


def manifest_source(graph_path: str | Path) -> str:
    """The manifest.json next to a graph (errors about a manifest field name this file)."""
    return str(Path(graph_path).parent / MANIFEST_NAME)


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_manifest(folder: str | Path, manifest: Manifest) -> Path:
    """Hash every graph file named in manifest.precisions and write manifest.json."""
    folder = Path(folder)
    hashes = {}
    for precision in manifest.precisions:
        for name in manifest.graph_files(precision):
            if (folder / name).is_file():
                hashes[name] = sha256_file(folder / name)
    manifest.files = BundleFiles(hashes)
    path = folder / MANIFEST_NAME
    path.write_text(json.dumps(manifest.to_dict(), indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return path


def load_manifest(folder: str | Path, verify: bool = True, precision: str | None = None) -> Manifest:
    """Read and check a bundle before any graph runs: the manifest present, of this format
    version and valid field by field; every `files` entry a file inside the folder; the
    graphs of `precision` (None: of every listed precision) present, and each carrying the
    same manifest in its metadata; and (verify=True) every file that exists matching its
    hash. A graph of another precision may be missing."""
    folder = Path(folder)
    if not folder.is_dir():
        raise BundleError(f"{folder}: bundle folder not found")
    path = folder / MANIFEST_NAME
    if not path.is_file():
        raise BundleError(f"{path}: bundle has no manifest")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise BundleError(f"{path}: unreadable manifest ({e})") from None
    manifest = Manifest.from_dict(data, source=str(path))
    if precision is not None:
        manifest.require_precision(precision, folder)
    needed = []
    for p in [precision] if precision else manifest.precisions:
        for name in manifest.graph_files(p):
            if name not in manifest.files:
                raise BundleError(f"{path}: lists precision {p} but no hash for {name}")
            needed.append(name)
    inside = folder.resolve()
    for name, digest in manifest.files.items():
        file = folder / name
        if file.resolve().parent != inside:
            raise BundleError(f"{path}: files entry {name!r} resolves outside the bundle folder; refusing to read it")
        if not file.is_file():
            if name in needed:
                raise BundleError(f"{file}: graph missing from the bundle")
            continue  # another precision's graph, not read by this run
        if verify and sha256_file(file) != digest:
            raise BundleError(f"{file}: hash does not match the manifest (the file was changed or corrupted)")
    for name in dict.fromkeys(needed):
        embedded = embedded_manifest(folder / name)
        copy = Manifest.from_dict(embedded, source=f"{folder / name} (its embedded manifest)", with_files=False)
        manifest.check_same_facts(copy, str(path), name)
    return manifest


# ---------------------------------------------------------------------------- embedded manifest
# Every graph carries the manifest (minus hashes) in its ONNX metadata_props under
# METADATA_KEY. Reading it needs neither onnx nor an engine: ModelProto's top-level fields
# are walked in the protobuf wire format, skipping the graph without reading it.
_MODEL_METADATA_PROPS = 14  # ModelProto.metadata_props (StringStringEntryProto: key = 1, value = 2)


def _varint(f) -> int | None:
    shift = result = 0
    while True:
        byte = f.read(1)
        if not byte:
            if shift:
                raise ValueError("truncated varint")
            return None
        result |= (byte[0] & 0x7F) << shift
        if not byte[0] & 0x80:
            return result
        shift += 7
        if shift > 63:
            raise ValueError("varint too long")


def _skip(f, wire_type: int) -> None:
    if wire_type == 0:
        _varint(f)
    elif wire_type == 1:
        f.seek(8, 1)
    elif wire_type == 2:
        f.seek(_varint(f), 1)
    elif wire_type == 5:
        f.seek(4, 1)
    else:
        raise ValueError(f"wire type {wire_type}")


def _entry(data: bytes) -> tuple[str, str]:
    import io

    f, fields = io.BytesIO(data), {}
    while (tag := _varint(f)) is not None:
        number, wire_type = tag >> 3, tag & 7
        if wire_type == 2 and number in (1, 2):
            fields[number] = f.read(_varint(f)).decode("utf-8")
        else:
            _skip(f, wire_type)
    return fields.get(1, ""), fields.get(2, "")


def read_metadata_props(path: str | Path) -> dict[str, str]:
    """The metadata_props of an ONNX file as {key: value}, without loading the graph."""
    props = {}
    size = Path(path).stat().st_size
    with open(path, "rb") as f:
        while (tag := _varint(f)) is not None:
            number, wire_type = tag >> 3, tag & 7
            if number == _MODEL_METADATA_PROPS and wire_type == 2:
                key, value = _entry(f.read(_varint(f)))
                props[key] = value
            else:
                _skip(f, wire_type)
            if f.tell() > size:
                raise ValueError("field runs past the end of the file")
    return props


def embedded_manifest(path: str | Path) -> dict:
    """The manifest a graph carries in its metadata (parsed JSON); BundleError naming the file
    when it is not an ONNX file or carries none."""
    try:
        text = read_metadata_props(path).get(METADATA_KEY)
    except (OSError, ValueError, UnicodeDecodeError) as e:
        raise BundleError(f"{path}: not a readable ONNX file ({e})") from None
    if text is None:
        raise BundleError(f"{path}: carries no {METADATA_KEY} metadata (not a graph written by fhtp-export)")
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise BundleError(f"{path}: its {METADATA_KEY} metadata is not JSON ({e})") from None
