"""The 31 functional hand types as joint-angle templates (static) or trajectories (dynamic).

Every type of the default taxonomy (models/hand_types.json) has a `HandTypeSpec`: a base
pose (see `hand.py` for the angle layout), how it holds an object (its grip), and for the
dynamic types an oscillation of some angles (and of the wrist) over time. Grips adapt to
the object: wrap grips curl each finger around a cylinder of the object's radius, tip
grips open or close until the thumb and finger tips are one object width apart.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .hand import POSE_DIM, HandShape, clip_pose, finger_slice, forward_kinematics, palm_centre

# Joint indices in the skeleton order.
WRIST, THUMB_TIP = 0, 4
TIP = {"thumb": 4, "index": 8, "middle": 12, "ring": 16, "little": 20}
DIP = {"index": 7, "middle": 11, "ring": 15, "little": 19}
PIP = {"index": 6, "middle": 10, "ring": 14, "little": 18}


def _pose(thumb, index, middle, ring, little) -> np.ndarray:
    return np.array([*thumb, *index, *middle, *ring, *little], dtype=np.float64)


def _fingers(mcp, pip, dip, abd=(0.05, 0.0, -0.05, -0.1)):
    """Four fingers with the same flexion and the given abductions."""
    return [(a, mcp, pip, dip) for a in abd]


@dataclass(frozen=True)
class HandTypeSpec:
    name: str
    pose: np.ndarray  # (POSE_DIM,) base angles
    # none: touches nothing; wrap: a cylinder along the hand's x axis against the palm;
    # tips: the object between the contact joints; palm: under the flat palm;
    # point: the index tip on a surface.
    grip: str = "none"
    contacts: tuple[int, ...] = ()
    wrap: tuple[int, ...] = ()  # fingers (1..4) that curl around the object
    osc: np.ndarray = field(default_factory=lambda: np.zeros(POSE_DIM))  # amplitudes, rad
    osc_shape: str = "sin"  # sin: symmetric; pulse: 0..1 (one-sided, e.g. a squeeze)
    freq_hz: float = 0.0
    wrist_roll: float = 0.0  # rad, twisting about the grip axis (dynamic tripod)
    wrist_push: float = 0.0  # m, along the palm normal (poking, pressing)
    close_delta: np.ndarray | None = None  # direction that closes a tip grip

    @property
    def dynamic(self) -> bool:
        return self.freq_hz > 0


def _osc(**amps) -> np.ndarray:
    """Oscillation amplitudes by name: thumb_mcp, index_pip, fingers_flex, ... ."""
    v = np.zeros(POSE_DIM)
    names = {"thumb_yaw": 0, "thumb_pitch": 1, "thumb_roll": 2, "thumb_mcp": 3, "thumb_ip": 4}
    for f, fname in enumerate(("index", "middle", "ring", "little"), start=1):
        s = finger_slice(f)
        for k, part in enumerate(("abd", "mcp", "pip", "dip")):
            names[f"{fname}_{part}"] = s.start + k
    for key, a in amps.items():
        if key == "fingers_flex":
            for f in range(1, 5):
                s = finger_slice(f)
                v[s.start + 1:s.stop] += a
        else:
            v[names[key]] += a
    return v


def _closing(thumb=True, fingers=(1,)) -> np.ndarray:
    d = np.zeros(POSE_DIM)
    if thumb:
        d[1] += 0.35
        d[3] += 0.25
        d[4] += 0.2
    for f in fingers:
        s = finger_slice(f)
        d[s.start + 1] += 0.3
        d[s.start + 2] += 0.3
        d[s.start + 3] += 0.15
    return d


RELAXED = _pose((0.55, 0.35, 0.0, 0.25, 0.25), (0.05, 0.30, 0.40, 0.25), (0.0, 0.35, 0.45, 0.3),
                (-0.03, 0.40, 0.50, 0.3), (-0.06, 0.45, 0.55, 0.3))
FIST_FINGERS = _fingers(1.55, 1.85, 1.0, abd=(0.0, 0.0, 0.0, -0.03))
CURLED = [(0.0, 1.25, 1.5, 0.85)] * 4

_T = TIP
SPECS: tuple[HandTypeSpec, ...] = (
    HandTypeSpec("Invisible", RELAXED),
    HandTypeSpec("Relaxed Hand", RELAXED),
    HandTypeSpec("Open Hand", _pose((1.05, 0.15, 0.0, 0.0, 0.0), (0.18, 0.0, 0.05, 0.05), (0.03, 0.0, 0.05, 0.05),
                                    (-0.12, 0.02, 0.05, 0.05), (-0.28, 0.05, 0.05, 0.05))),
    HandTypeSpec("Fist", _pose((0.35, 0.95, 0.0, 0.55, 0.65), *FIST_FINGERS)),
    HandTypeSpec("Thumb Up", _pose((0.15, 0.0, 0.0, -0.15, -0.1), *FIST_FINGERS)),
    # Power grasps: the fingers conform to the cylinder (see fit_grip).
    HandTypeSpec("Large Diameter", _pose((0.8, 0.9, 0.0, 0.3, 0.3), *_fingers(0.5, 0.7, 0.5, (0.06, 0.0, -0.05, -0.12))),
                 grip="wrap", wrap=(1, 2, 3, 4)),
    HandTypeSpec("Medium Wrap", _pose((0.55, 1.0, 0.0, 0.45, 0.5), *_fingers(0.9, 1.3, 0.8, (0.03, 0.0, -0.03, -0.08))),
                 grip="wrap", wrap=(1, 2, 3, 4)),
    HandTypeSpec("Adducted Thumb", _pose((0.12, 0.35, 0.0, 0.15, 0.1), *_fingers(0.9, 1.3, 0.8, (0.0, 0.0, -0.02, -0.06))),
                 grip="wrap", wrap=(1, 2, 3, 4)),
    HandTypeSpec("Fixed Hook", _pose((0.6, 0.1, 0.0, 0.05, 0.1), *_fingers(0.25, 1.5, 0.95, (0.0, 0.0, -0.02, -0.05))),
                 grip="tips", contacts=(PIP["index"], PIP["middle"], PIP["ring"], DIP["index"], DIP["middle"], DIP["ring"])),
    HandTypeSpec("Index Finger", _pose((0.5, 0.95, 0.0, 0.4, 0.4), (0.0, 0.35, 0.15, 0.1), *_fingers(0.9, 1.3, 0.8, (0.0, -0.03, -0.08))),
                 grip="wrap", wrap=(2, 3, 4)),
    HandTypeSpec("Extension Type", _pose((0.95, 0.95, 0.0, 0.1, 0.05), *_fingers(0.55, 0.1, 0.05, (0.04, 0.0, -0.03, -0.07))),
                 grip="tips", contacts=(_T["thumb"], _T["index"], _T["middle"]), close_delta=_closing(True, (1, 2, 3, 4))),
    HandTypeSpec("Disk Grip", _pose((1.2, 0.75, 0.0, 0.2, 0.2), *_fingers(0.45, 0.55, 0.35, (0.22, 0.05, -0.13, -0.3))),
                 grip="palm"),
    # Intermediate grasps.
    HandTypeSpec("Stick", _pose((0.5, 0.85, 0.0, 0.3, 0.5), (0.0, 0.75, 0.9, 0.5), (0.0, 0.85, 0.95, 0.5),
                                (0.0, 1.25, 1.5, 0.9), (0.0, 1.3, 1.55, 0.9)),
                 grip="tips", contacts=(_T["thumb"], DIP["index"], DIP["middle"]), close_delta=_closing(True, (1, 2))),
    HandTypeSpec("Writing Tripod", _pose((0.5, 0.9, 0.0, 0.3, 0.55), (0.02, 0.6, 0.7, 0.25), (0.0, 0.8, 1.1, 0.6),
                                         (0.0, 1.1, 1.4, 0.8), (0.0, 1.15, 1.45, 0.8)),
                 grip="tips", contacts=(_T["thumb"], _T["index"], DIP["middle"]), close_delta=_closing(True, (1, 2))),
    HandTypeSpec("Lateral Tripod", _pose((0.2, 0.45, -0.4, 0.3, 0.25), (0.0, 1.0, 1.2, 0.6), (0.0, 1.1, 1.3, 0.7),
                                         (0.0, 1.3, 1.6, 0.9), (0.0, 1.35, 1.6, 0.9)),
                 grip="tips", contacts=(_T["thumb"], PIP["index"], DIP["index"]), close_delta=_closing(True, ())),
    HandTypeSpec("Abduction Grip", _pose((0.4, 0.8, 0.0, 0.5, 0.6), (-0.14, 0.45, 0.3, 0.2), (0.14, 0.45, 0.3, 0.2), *CURLED[:2]),
                 grip="tips", contacts=(DIP["index"], DIP["middle"])),
    HandTypeSpec("Thumb Tucked", _pose((0.2, 1.2, 0.0, 0.8, 0.6), *_fingers(1.0, 1.1, 0.6, (0.02, 0.0, -0.02, -0.05))),
                 grip="tips", contacts=(_T["thumb"], PIP["index"], PIP["middle"])),
    # Precision grasps.
    HandTypeSpec("Parallel Extension", _pose((1.0, 1.0, 0.0, 0.0, 0.0), *_fingers(0.7, 0.0, 0.0, (0.05, 0.0, -0.04, -0.08))),
                 grip="tips", contacts=(_T["thumb"], _T["index"], _T["middle"]), close_delta=_closing(True, (1, 2, 3, 4))),
    HandTypeSpec("Prismatic Finger", _pose((0.9, 1.0, 0.0, 0.2, 0.2), *_fingers(0.75, 0.5, 0.3, (0.03, 0.0, -0.03, -0.06))),
                 grip="tips", contacts=(_T["thumb"], _T["index"], _T["middle"], _T["ring"], _T["little"]),
                 close_delta=_closing(True, (1, 2, 3, 4))),
    HandTypeSpec("Tip Pinch", _pose((0.7, 1.0, 0.0, 0.3, 0.5), (0.0, 0.8, 0.95, 0.65), (0.0, 0.5, 0.6, 0.4),
                                    (-0.03, 0.55, 0.65, 0.4), (-0.06, 0.6, 0.7, 0.4)),
                 grip="tips", contacts=(_T["thumb"], _T["index"]), close_delta=_closing(True, (1,))),
    HandTypeSpec("Pincer", _pose((0.7, 1.0, 0.0, 0.2, 0.1), (0.0, 0.7, 0.6, 0.1), *CURLED[:3]),
                 grip="tips", contacts=(_T["thumb"], _T["index"]), close_delta=_closing(True, (1,))),
    HandTypeSpec("Precision Disc", _pose((1.1, 1.0, 0.0, 0.2, 0.3), *_fingers(0.5, 0.7, 0.4, (0.2, 0.05, -0.12, -0.28))),
                 grip="tips", contacts=(_T["thumb"], _T["index"], _T["middle"], _T["ring"], _T["little"]),
                 close_delta=_closing(True, (1, 2, 3, 4))),
    HandTypeSpec("Tripod", _pose((0.8, 1.0, 0.0, 0.3, 0.4), (0.05, 0.7, 0.8, 0.5), (-0.02, 0.75, 0.85, 0.5),
                                 (0.0, 0.9, 1.1, 0.6), (0.0, 0.95, 1.15, 0.6)),
                 grip="tips", contacts=(_T["thumb"], _T["index"], _T["middle"]), close_delta=_closing(True, (1, 2))),
    HandTypeSpec("Quadpod", _pose((0.8, 1.0, 0.0, 0.3, 0.4), (0.06, 0.7, 0.8, 0.5), (0.0, 0.75, 0.85, 0.5),
                                  (-0.05, 0.7, 0.8, 0.5), (0.0, 0.95, 1.15, 0.6)),
                 grip="tips", contacts=(_T["thumb"], _T["index"], _T["middle"], _T["ring"]), close_delta=_closing(True, (1, 2, 3))),
    # Control types (dynamic).
    HandTypeSpec("Dynamic Tripod", _pose((0.8, 1.0, 0.0, 0.3, 0.4), (0.05, 0.7, 0.8, 0.5), (-0.02, 0.75, 0.85, 0.5),
                                         (0.0, 0.9, 1.1, 0.6), (0.0, 0.95, 1.15, 0.6)),
                 grip="tips", contacts=(_T["thumb"], _T["index"], _T["middle"]), close_delta=_closing(True, (1, 2)),
                 osc=_osc(thumb_mcp=0.12, thumb_ip=0.1, index_pip=0.12, middle_pip=0.1, thumb_roll=0.1),
                 freq_hz=1.2, wrist_roll=0.45),
    HandTypeSpec("Poking", _pose((0.35, 0.9, 0.0, 0.5, 0.6), (0.0, 0.15, 0.1, 0.05), *FIST_FINGERS[1:]),
                 grip="point", contacts=(_T["index"],), osc=_osc(index_mcp=0.12, index_pip=0.08), osc_shape="pulse",
                 freq_hz=2.0, wrist_push=0.014),
    HandTypeSpec("Spray", _pose((0.55, 1.0, 0.0, 0.45, 0.5), (0.0, 0.55, 0.95, 0.5), *_fingers(0.9, 1.3, 0.8, (0.0, -0.03, -0.08))),
                 grip="wrap", wrap=(2, 3, 4), osc=_osc(index_mcp=0.2, index_pip=0.45, index_dip=0.2), osc_shape="pulse",
                 freq_hz=1.6),
    HandTypeSpec("Bend Index Finger", _pose((0.5, 0.7, 0.0, 0.3, 0.3), (0.0, 0.45, 0.5, 0.35), *[(0.0, 0.9, 1.1, 0.6)] * 3),
                 grip="point", contacts=(_T["index"],), osc=_osc(index_mcp=0.35, index_pip=0.3, index_dip=0.15), osc_shape="pulse",
                 freq_hz=1.3, wrist_push=0.004),
    HandTypeSpec("Extended Index Curl", _pose((0.4, 0.9, 0.0, 0.4, 0.5), (0.0, 0.25, 0.15, 0.1), *CURLED[1:]),
                 grip="point", contacts=(_T["index"],), osc=_osc(index_mcp=0.45, index_pip=0.85, index_dip=0.5), osc_shape="pulse",
                 freq_hz=1.0),
    HandTypeSpec("Dynamic Flatten", _pose((0.6, 0.1, 0.0, 0.0, 0.0), *_fingers(-0.05, 0.02, 0.02, (0.06, 0.01, -0.04, -0.1))),
                 grip="palm", osc=_osc(fingers_flex=0.05), freq_hz=1.0, wrist_push=0.004),
    HandTypeSpec("Hand Clench", _pose((0.55, 1.0, 0.0, 0.4, 0.45), *_fingers(0.75, 1.0, 0.6, (0.03, 0.0, -0.03, -0.08))),
                 grip="wrap", wrap=(1, 2, 3, 4), osc=_osc(fingers_flex=0.3, thumb_mcp=0.25, thumb_ip=0.2), osc_shape="pulse",
                 freq_hz=1.1),
)
SPEC_BY_NAME = {s.name: s for s in SPECS}


def spec(name: str) -> HandTypeSpec:
    return SPEC_BY_NAME[name]


def wrap_angles(shape: HandShape, radius_m: float, finger: int) -> tuple[float, float, float]:
    """MCP, PIP, DIP flexion that lays finger 1..4 around a cylinder of radius_m.

    The phalanges become chords of a circle of radius R = object radius + finger radius
    that touches the palm at the MCP: each chord of length l subtends 2 asin(l / 2R), and
    each joint turns by the mean of its two neighbouring chords' angles.
    """
    _, _, _, bones = shape.bones()
    R = radius_m + shape.radii()[finger, 1]
    alpha = [2.0 * np.arcsin(min(1.0, length / (2.0 * R))) for length in bones[finger - 1]]
    return alpha[0] / 2.0, (alpha[0] + alpha[1]) / 2.0, (alpha[1] + alpha[2]) / 2.0


@dataclass
class Grip:
    """A hand type fitted to one object size: the pose and where the object sits."""

    pose: np.ndarray  # (POSE_DIM,)
    anchor: np.ndarray  # (3,) hand frame, metres: the object's grip point goes here
    spec: HandTypeSpec


def fit_grip(sp: HandTypeSpec, shape: HandShape, size_m: float, left: bool = False) -> Grip:
    """Adapt the template to an object of characteristic size (radius for wraps, width
    between the contacts for tip grips, thickness for palm grips) in metres."""
    pose = sp.pose.copy()
    pad = float(shape.radii()[1, 2])
    if sp.grip == "wrap":
        for f in sp.wrap:
            s = finger_slice(f)
            pose[s.start + 1:s.stop] = wrap_angles(shape, size_m, f)
        pose = clip_pose(pose)
        joints = forward_kinematics(pose, shape)
        mcp_y = joints[[5, 9, 13, 17], 1].mean()
        anchor = np.array([joints[[5, 9, 13, 17], 0].mean(), 0.92 * mcp_y, size_m + pad * 1.1])
    elif sp.grip == "tips":
        pose = _fit_aperture(sp, shape, pose, target=size_m + 2 * pad)
        joints = forward_kinematics(pose, shape)
        anchor = joints[list(sp.contacts)].mean(axis=0)
        if sp.name == "Fixed Hook":  # the handle hangs in the curled fingers
            anchor = anchor + np.array([0.0, 0.0, size_m * 0.5])
    elif sp.grip == "palm":
        pose = clip_pose(pose)
        anchor = palm_centre(shape) + np.array([0.0, 0.012, pad * 1.3])
    elif sp.grip == "point":
        pose = clip_pose(pose)
        joints = forward_kinematics(pose, shape)
        anchor = joints[8] + np.array([0.0, 0.0, pad])
    else:
        pose = clip_pose(pose)
        anchor = palm_centre(shape) + np.array([0.0, 0.0, 0.03])
    if left:
        anchor = anchor * np.array([-1.0, 1.0, 1.0])
    return Grip(pose=pose, anchor=anchor, spec=sp)


def _fit_aperture(sp: HandTypeSpec, shape: HandShape, pose: np.ndarray, target: float) -> np.ndarray:
    """Open or close a tip grip along close_delta until the spread of the contacts is target."""
    if sp.close_delta is None or len(sp.contacts) < 2:
        return clip_pose(pose)
    contacts = list(sp.contacts)

    def spread(s: float) -> float:
        j = forward_kinematics(clip_pose(pose + s * sp.close_delta), shape)[contacts]
        # Thumb against the mean of the others; else the largest pairwise distance.
        if contacts[0] == THUMB_TIP:
            return float(np.linalg.norm(j[0] - j[1:].mean(axis=0)))
        return float(np.max(np.linalg.norm(j[:, None] - j[None], axis=-1)))

    # The spread shrinks as s grows, until the contacts meet; take the first crossing from
    # the open side, then refine it by bisection.
    grid = np.linspace(-1.6, 1.6, 33)
    values = [spread(s) for s in grid]
    if values[0] <= target:
        return clip_pose(pose + grid[0] * sp.close_delta)
    k = next((i for i, v in enumerate(values) if v <= target), None)
    if k is None:  # cannot close that far: the tightest closure
        return clip_pose(pose + grid[int(np.argmin(values))] * sp.close_delta)
    lo, hi = grid[k - 1], grid[k]
    for _ in range(14):
        mid = 0.5 * (lo + hi)
        if spread(mid) > target:
            lo = mid
        else:
            hi = mid
    return clip_pose(pose + 0.5 * (lo + hi) * sp.close_delta)


def oscillation(sp: HandTypeSpec, t_s: float, phase: float = 0.0) -> float:
    """The dynamic type's drive in [-1, 1] (sin) or [0, 1] (pulse) at time t_s seconds."""
    if not sp.dynamic:
        return 0.0
    x = 2.0 * np.pi * sp.freq_hz * t_s + phase
    return float(np.sin(x)) if sp.osc_shape == "sin" else float(0.5 - 0.5 * np.cos(x))


def dynamic_pose(grip: Grip, t_s: float, phase: float = 0.0) -> np.ndarray:
    """The grip's pose at time t_s: the base plus the type's oscillation."""
    return clip_pose(grip.pose + oscillation(grip.spec, t_s, phase) * grip.spec.osc)
