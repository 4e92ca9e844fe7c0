"""Object categories as primitives with per-category shape and colour ranges.

Each object lives in its own frame: origin at the centre of its base on the table, +z up.
It is a list of parts (cylinders, boxes, spheres, a handle arc); a part may be the
object's lid or cap, which actions move relative to the body. `targets` says where on
the object a hand takes it and how big the held part is there (the size a grip adapts to).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Part:
    kind: str  # cylinder | box | sphere | handle
    centre: np.ndarray  # (3,) object frame, metres
    dims: tuple[float, ...]  # cylinder: (radius, half height); box: half extents; sphere: (radius,); handle: (arc radius, tube radius)
    colour: tuple[int, int, int]  # RGB albedo
    movable: bool = False  # the cap / lid
    shiny: float = 0.2  # specular highlight strength
    stripe: tuple | None = None  # (z0, z1, RGB): a printed band (cylinders) or face print (boxes)
    axis: np.ndarray | None = None  # cylinder axis in the object frame (None: +z)


@dataclass
class GraspTarget:
    point: np.ndarray  # (3,) object frame: where the grip anchor goes
    axis: np.ndarray  # (3,) object frame: the held part's axis
    size_m: float  # radius for wraps, width for tip grips, thickness for palm grips
    approach: str = "side"  # side: the hand comes in horizontally; top: from above


@dataclass
class ObjectInstance:
    category: str
    kind: str
    parts: list[Part]
    targets: dict[str, GraspTarget]
    height_m: float
    footprint_m: float  # radius of the base, for placement and shadows
    soft: bool = False  # deforms when squeezed
    extra: dict = field(default_factory=dict)


def _jitter(rng: np.random.Generator, rgb, amount: float = 18.0) -> tuple[int, int, int]:
    c = np.asarray(rgb, dtype=np.float64) + rng.normal(0, amount, 3)
    return tuple(int(v) for v in np.clip(c, 0, 255))


def _pick(rng: np.random.Generator, colours) -> tuple[int, int, int]:
    return _jitter(rng, colours[int(rng.integers(len(colours)))])


Z = np.array([0.0, 0.0, 1.0])
X = np.array([1.0, 0.0, 0.0])
Y = np.array([0.0, 1.0, 0.0])


def _bottle(rng):
    r = rng.uniform(0.032, 0.042)
    h = rng.uniform(0.17, 0.22)
    body = _pick(rng, [(240, 150, 40), (250, 200, 60), (230, 90, 40), (200, 220, 120)])
    label = _pick(rng, [(245, 245, 240), (40, 120, 60), (200, 40, 40), (30, 60, 160)])
    cap_r = r * rng.uniform(0.42, 0.52)
    neck_h = 0.18 * h
    cap_h = rng.uniform(0.018, 0.024)
    cap = _pick(rng, [(30, 130, 60), (220, 40, 30), (240, 240, 240), (30, 60, 170)])
    body_h = h - neck_h - cap_h
    parts = [Part("cylinder", np.array([0, 0, body_h / 2]), (r, body_h / 2), body, stripe=(0.3 * body_h, 0.72 * body_h, label), shiny=0.5),
             Part("cylinder", np.array([0, 0, body_h + neck_h / 2]), (cap_r * 1.25, neck_h / 2), body, shiny=0.5),
             Part("cylinder", np.array([0, 0, h - cap_h / 2]), (cap_r, cap_h / 2), cap, movable=True, shiny=0.3)]
    targets = {"body": GraspTarget(np.array([0, 0, 0.5 * body_h]), Z, r),
               "cap": GraspTarget(np.array([0, 0, h - cap_h / 2]), Z, 2 * cap_r, "top")}
    return parts, targets, h, r


def _carton(rng):
    w, d = rng.uniform(0.065, 0.08), rng.uniform(0.065, 0.08)
    h = rng.uniform(0.17, 0.21)
    base = _pick(rng, [(245, 245, 245), (230, 230, 215), (250, 240, 200)])
    print_ = _pick(rng, [(40, 90, 190), (200, 40, 40), (40, 150, 60), (250, 170, 30)])
    top = 0.022
    parts = [Part("box", np.array([0, 0, (h - top) / 2]), (w / 2, d / 2, (h - top) / 2), base, stripe=(0.25, 0.75, print_)),
             Part("box", np.array([0, 0, h - top / 2]), (w / 2, d * 0.18, top / 2), base)]
    targets = {"body": GraspTarget(np.array([0, 0, 0.45 * h]), Z, 0.5 * (w + d) / 2 * 1.08)}
    return parts, targets, h, 0.5 * np.hypot(w, d)


def _can(rng):
    r = rng.uniform(0.031, 0.034)
    h = rng.uniform(0.115, 0.125)
    body = _pick(rng, [(200, 20, 30), (20, 60, 160), (230, 230, 235), (30, 140, 60), (250, 200, 0)])
    metal = (190, 190, 195)
    parts = [Part("cylinder", np.array([0, 0, h / 2]), (r, h / 2), body, shiny=0.8, stripe=(0.42 * h, 0.58 * h, metal)),
             Part("cylinder", np.array([0, 0, h + 0.002]), (r * 0.9, 0.003), metal, shiny=0.9)]
    targets = {"body": GraspTarget(np.array([0, 0, 0.5 * h]), Z, r)}
    return parts, targets, h, r


def _mug(rng):
    r = rng.uniform(0.038, 0.045)
    h = rng.uniform(0.085, 0.105)
    body = _pick(rng, [(240, 240, 235), (30, 70, 150), (200, 60, 50), (60, 60, 60), (240, 200, 80)])
    arc = rng.uniform(0.028, 0.034)
    parts = [Part("cylinder", np.array([0, 0, h / 2]), (r, h / 2), body, shiny=0.6),
             Part("handle", np.array([r + arc * 0.55, 0, h * 0.52]), (arc, 0.0065), body, shiny=0.6)]
    # The handle: a loop on +x; fingers hook through it (axis vertical).
    targets = {"handle": GraspTarget(np.array([r + arc * 1.1, 0, h * 0.52]), Z, 0.012),
               "body": GraspTarget(np.array([0, 0, 0.5 * h]), Z, r)}
    return parts, targets, h, r


def _sponge(rng):
    w, d, h = rng.uniform(0.085, 0.11), rng.uniform(0.06, 0.072), rng.uniform(0.032, 0.042)
    soft = _pick(rng, [(250, 210, 60), (240, 150, 60), (120, 200, 230), (240, 120, 170)])
    scrub = _pick(rng, [(40, 130, 60), (30, 90, 50), (60, 60, 160)])
    parts = [Part("box", np.array([0, 0, h * 0.38]), (w / 2, d / 2, h * 0.38), soft, shiny=0.0),
             Part("box", np.array([0, 0, h * 0.88]), (w / 2, d / 2, h * 0.12), scrub, shiny=0.0)]
    targets = {"body": GraspTarget(np.array([0, 0, 0.5 * h]), X, d / 2 * 0.85),
               "top": GraspTarget(np.array([0, 0, h]), Z, 0.0, "top")}
    return parts, targets, h, 0.5 * np.hypot(w, d)


def _ball(rng):
    r = rng.uniform(0.033, 0.042)
    col = _pick(rng, [(230, 60, 40), (240, 200, 30), (60, 160, 220), (250, 130, 30), (120, 200, 80)])
    parts = [Part("sphere", np.array([0, 0, r]), (r,), col, shiny=0.4)]
    targets = {"body": GraspTarget(np.array([0, 0, r]), Z, r * 0.9)}
    return parts, targets, 2 * r, r


def _card(rng):
    w, d, t = rng.uniform(0.085, 0.105), rng.uniform(0.055, 0.07), 0.0025
    base = _pick(rng, [(245, 245, 245), (250, 235, 200), (200, 230, 250), (250, 220, 220)])
    print_ = _pick(rng, [(40, 80, 160), (180, 40, 40), (30, 120, 70), (30, 30, 30)])
    parts = [Part("box", np.array([0, 0, t / 2]), (w / 2, d / 2, t / 2), base, stripe=(0.15, 0.55, print_), shiny=0.1)]
    targets = {"top": GraspTarget(np.array([0, 0, t]), Z, 0.0, "top"),
               "edge": GraspTarget(np.array([0, -d * 0.38, t]), X, 0.004, "top")}
    return parts, targets, t, 0.5 * np.hypot(w, d)


def _pen(rng):
    L, r = rng.uniform(0.13, 0.15), rng.uniform(0.0045, 0.006)
    col = _pick(rng, [(30, 60, 170), (20, 20, 20), (200, 30, 30), (240, 240, 240), (40, 140, 60)])
    tip = (60, 60, 60)
    # Lying along x on the table.
    parts = [Part("cylinder", np.array([0, 0, r]), (r * 0.7, L * 0.5), tip, shiny=0.3, axis=X),
             Part("cylinder", np.array([0, 0, r]), (r, L * 0.42), col, shiny=0.6, axis=X)]
    targets = {"body": GraspTarget(np.array([-0.01, 0, r]), X, 2 * r, "top")}
    return parts, targets, 2 * r, L / 2


def _spray(rng):
    r = rng.uniform(0.03, 0.036)
    h = rng.uniform(0.16, 0.19)
    body = _pick(rng, [(250, 250, 250), (90, 170, 230), (120, 200, 110), (240, 120, 160)])
    head = _pick(rng, [(250, 250, 250), (30, 30, 30), (230, 60, 40), (40, 90, 200)])
    neck = 0.025
    parts = [Part("cylinder", np.array([0, 0, h / 2]), (r, h / 2), body, shiny=0.6, stripe=(0.25 * h, 0.6 * h, _pick(rng, [(250, 250, 250), (250, 220, 60)]))),
             Part("cylinder", np.array([0, 0, h + neck / 2]), (r * 0.45, neck / 2), head),
             Part("box", np.array([0.0, -0.012, h + neck + 0.014]), (0.014, 0.032, 0.014), head),
             Part("box", np.array([0.0, -0.028, h + neck - 0.012]), (0.006, 0.004, 0.018), head)]
    targets = {"body": GraspTarget(np.array([0, 0, h + 0.004]), Z, r * 0.5)}
    return parts, targets, h + neck + 0.03, r


def _jar(rng):
    r = rng.uniform(0.04, 0.05)
    h = rng.uniform(0.09, 0.12)
    glass = _pick(rng, [(150, 80, 40), (200, 60, 60), (230, 180, 60), (120, 70, 40)])
    lid = _pick(rng, [(200, 200, 205), (220, 180, 40), (200, 40, 40), (250, 250, 250)])
    lid_h = rng.uniform(0.014, 0.02)
    parts = [Part("cylinder", np.array([0, 0, h / 2]), (r, h / 2), glass, shiny=0.7, stripe=(0.3 * h, 0.7 * h, _pick(rng, [(245, 240, 220), (250, 250, 250)]))),
             Part("cylinder", np.array([0, 0, h + lid_h / 2]), (r * 1.04, lid_h / 2), lid, movable=True, shiny=0.8)]
    targets = {"body": GraspTarget(np.array([0, 0, 0.45 * h]), Z, r),
               "cap": GraspTarget(np.array([0, 0, h + lid_h]), Z, 2.08 * r, "top")}
    return parts, targets, h + lid_h, r


def _phone(rng):
    w, d, t = rng.uniform(0.068, 0.078), rng.uniform(0.14, 0.16), 0.008
    case = _pick(rng, [(25, 25, 28), (200, 200, 205), (30, 50, 90), (150, 30, 40)])
    screen = (20, 30, 45)
    parts = [Part("box", np.array([0, 0, t / 2]), (w / 2, d / 2, t / 2), case, shiny=0.4, stripe=(0.06, 0.94, screen))]
    targets = {"top": GraspTarget(np.array([0, 0.01, t]), Z, 0.0, "top")}
    return parts, targets, t, 0.5 * np.hypot(w, d)


# name -> (primitive kind, builder). Kinds: the primitive each category is made of.
CATEGORIES = {
    "juice_bottle": ("bottle", _bottle),
    "milk_carton": ("box", _carton),
    "soda_can": ("can", _can),
    "mug": ("mug", _mug),
    "sponge": ("sponge", _sponge),
    "ball": ("sphere", _ball),
    "card": ("sheet", _card),
    "pen": ("stick", _pen),
    "spray_bottle": ("spray", _spray),
    "jar": ("disc", _jar),
    "phone": ("box", _phone),
}


def sample_object(category: str, rng: np.random.Generator) -> ObjectInstance:
    kind, build = CATEGORIES[category]
    parts, targets, h, foot = build(rng)
    return ObjectInstance(category=category, kind=kind, parts=parts, targets=targets, height_m=float(h),
                          footprint_m=float(foot), soft=category in ("sponge", "ball"))
