"""fhtp-synth: a procedural egocentric hand-action generator writing FPHA / H2O layouts.

hand.py (kinematic hand), poses.py (the 31 hand types), objects.py (primitive objects),
actions.py (phase scripts), scene.py (one sequence's simulation), render.py (OpenCV
rendering), generate.py (the driver and writers), cli.py (fhtp-synth).
"""
from .generate import SynthConfig, SynthError, generate

__all__ = ["SynthConfig", "SynthError", "generate"]
