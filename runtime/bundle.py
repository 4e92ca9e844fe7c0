"""The bundle: the graph contract and the manifest, shared by the exporter and the runtime.

A bundle is a folder with encoder.onnx, local.onnx, global.onnx (and *_int8.onnx when
quantized) and manifest.json. The names, dtypes and shapes below are the contract; the
exporter builds graphs to it and the runtime feeds them by it, so neither may hard-code
a name of its own. Symbols in shapes: N frames, B batch, k segment length, K clip length,
C feature width, D token width, J joints (21 per hand), Hn typed hands, T hand types,
O objects, A actions, H, W the input size.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

BUNDLE_FORMAT = "fhtp-bundle"
BUNDLE_FORMAT_VERSION = 1
MANIFEST_NAME = "manifest.json"
METADATA_KEY = "fhtp_manifest"  # the manifest (minus hashes) as JSON in each graph's metadata_props
# The initializer of local.onnx that holds the hand-type text table (T, E), read by a Gather
# on the argmax hand type (text-prior models only).
TEXT_TABLE_INITIALIZER = "hand_type_text_table"


@dataclass(frozen=True)
class TensorSpec:
    name: str
    dtype: str  # numpy dtype name: "uint8", "float32", "bool"
    shape: tuple[str, ...]  # symbols, resolved against a manifest by `resolve_shape`


@dataclass(frozen=True)
class GraphSpec:
    name: str  # "encoder", "local", "global"
    file: str
    inputs: tuple[TensorSpec, ...]
    outputs: tuple[TensorSpec, ...]
    optional_outputs: tuple[str, ...] = ()  # absent from models that lack the head


ENCODER = GraphSpec(
    "encoder", "encoder.onnx",
    inputs=(TensorSpec("image", "uint8", ("N", "H", "W", "3")),),
    outputs=(TensorSpec("feature", "float32", ("N", "C")),),
)
LOCAL = GraphSpec(
    "local", "local.onnx",
    inputs=(TensorSpec("feature", "float32", ("B", "k", "C")),
            TensorSpec("valid", "bool", ("B", "k")),
            TensorSpec("intrinsics", "float32", ("B", "3", "3"))),
    outputs=(TensorSpec("joints2d", "float32", ("B", "k", "J", "2")),
             TensorSpec("joints3d", "float32", ("B", "k", "J", "3")),
             TensorSpec("object_prob", "float32", ("B", "k", "O")),
             TensorSpec("hand_type_prob", "float32", ("B", "k", "Hn", "T")),
             TensorSpec("token", "float32", ("B", "k", "D"))),
    optional_outputs=("hand_type_prob",),
)
GLOBAL = GraphSpec(
    "global", "global.onnx",
    inputs=(TensorSpec("token", "float32", ("B", "K", "D")),
            TensorSpec("valid", "bool", ("B", "K"))),
    outputs=(TensorSpec("action_prob", "float32", ("B", "A")),),
)
GRAPHS = (ENCODER, LOCAL, GLOBAL)
GRAPHS_BY_NAME = {g.name: g for g in GRAPHS}
PRECISIONS = ("fp32", "int8")


def graph_file(graph: str, precision: str = "fp32") -> str:
    """File name of a graph in a bundle: encoder.onnx, encoder_int8.onnx, ..."""
    base = GRAPHS_BY_NAME[graph].file
    return base if precision == "fp32" else base.replace(".onnx", f"_{precision}.onnx")


class BundleError(ValueError):
    """A bundle is missing, incomplete, of another format, or altered; the message names the file."""


@dataclass
class Manifest:
    """Everything a consumer needs besides the graphs. Stored as manifest.json."""

    config: dict  # the full FHTPConfig as a dict
    labels: dict  # {"actions": [...], "objects": [...], "hand_types": [...]}
    taxonomy: dict  # the hand-type taxonomy (names, hierarchy, descriptions)
    input: dict  # {"width", "height", "color_order", "layout": "NHWC", "dtype": "uint8"}
    stream: dict  # {"spacing", "segment_length", "clip_length"}
    hands: dict  # {"num_hands", "hand_names", "typed_hands", "joints_per_hand", "joint_names", "bones"}
    default_intrinsics: dict  # {"fx", "fy", "cx", "cy", "width", "height"}: at that source resolution
    text_table: dict  # {"source", "rows", "dim", "prompt"}
    dims: dict  # {"C", "D", "J", "Hn", "T", "O", "A", "k", "K", "H", "W"}
    precisions: list[str] = field(default_factory=lambda: ["fp32"])
    files: dict = field(default_factory=dict)  # file name -> sha256 hex
    parity: dict = field(default_factory=dict)  # figures measured at export
    quantization: dict = field(default_factory=dict)  # INT8 agreement figures
    cost: dict = field(default_factory=dict)  # per-graph FLOPs/OPs and parameter counts
    versions: dict = field(default_factory=dict)  # package versions that made the bundle
    created: str = ""
    format: str = BUNDLE_FORMAT
    format_version: int = BUNDLE_FORMAT_VERSION

    @property
    def has_hand_type(self) -> bool:
        return self.config.get("hand_type_feature", "none") != "none"

    def to_dict(self) -> dict:
        from dataclasses import asdict

        return asdict(self)

    def metadata_json(self) -> str:
        """The manifest without file hashes (a graph cannot hold its own hash)."""
        d = self.to_dict()
        d.pop("files", None)
        return json.dumps(d, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict, source: str = MANIFEST_NAME) -> "Manifest":
        if not isinstance(data, dict):
            raise BundleError(f"{source}: the manifest must be a JSON object")
        if data.get("format") != BUNDLE_FORMAT:
            raise BundleError(f"{source}: not an fhtp bundle manifest (format {data.get('format')!r})")
        if data.get("format_version") != BUNDLE_FORMAT_VERSION:
            raise BundleError(f"{source}: bundle format version {data.get('format_version')!r}; this fhtp reads "
                              f"version {BUNDLE_FORMAT_VERSION} (re-export the model)")
        known = set(cls.__dataclass_fields__)
        missing = [k for k in ("config", "labels", "input", "stream", "hands", "default_intrinsics", "dims", "files")
                   if k not in data]
        if missing:
            raise BundleError(f"{source}: manifest lacks {', '.join(missing)}")
        try:
            return cls(**{k: v for k, v in data.items() if k in known})
        except TypeError as e:
            raise BundleError(f"{source}: malformed manifest ({e})") from None

    def resolve_shape(self, spec: TensorSpec, **free: int) -> tuple[int | str, ...]:
        """Concrete shape of a contract tensor; symbols not fixed by the manifest stay strings
        unless given in `free` (e.g. N=4)."""
        dims = {**{k: int(v) for k, v in self.dims.items()}, **free}
        return tuple(int(s) if s.isdigit() else dims.get(s, s) for s in spec.shape)


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_manifest(folder: str | Path, manifest: Manifest) -> Path:
    """Hash every graph file named in manifest.precisions and write manifest.json."""
    folder = Path(folder)
    manifest.files = {}
    for precision in manifest.precisions:
        for g in GRAPHS:
            name = graph_file(g.name, precision)
            if (folder / name).is_file():
                manifest.files[name] = sha256_file(folder / name)
    path = folder / MANIFEST_NAME
    path.write_text(json.dumps(manifest.to_dict(), indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return path


def load_manifest(folder: str | Path, verify: bool = True) -> Manifest:
    """Read and check a bundle: manifest present and of this format version, every graph
    for every listed precision present, and (verify=True) every file matching its hash."""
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
    for precision in manifest.precisions:
        for g in GRAPHS:
            name = graph_file(g.name, precision)
            if name not in manifest.files:
                raise BundleError(f"{path}: lists precision {precision} but no hash for {name}")
    for name, digest in manifest.files.items():
        file = folder / name
        if not file.is_file():
            raise BundleError(f"{file}: graph missing from the bundle")
        if verify and sha256_file(file) != digest:
            raise BundleError(f"{file}: hash does not match the manifest (the file was changed or corrupted)")
    return manifest
