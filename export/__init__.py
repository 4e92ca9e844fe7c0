"""fhtp.export: an FHTP model -> a bundle of three ONNX graphs (encoder, local, global) with a
manifest, parity measured against PyTorch, optional INT8; the `fhtp-export` CLI."""
from .errors import ExportError
from .exporter import export_bundle

__all__ = ["ExportError", "export_bundle"]
