"""A kinematic 21-joint hand: bone lengths, joint limits, per-subject size, forward kinematics.

Hand frame (metres, right hand): origin at the wrist, +y distal (wrist toward the middle
MCP), +z palmar (out of the palm), +x = y × z, which is the thumb side of a right hand.
A left hand is the mirror image (x negated) of a right hand with the same angles.

Pose vector (POSE_DIM = 21 angles, radians):
    0-4   thumb: yaw (in the palm plane, from +y toward +x), pitch (toward the palm, +z),
          roll (turns the thumb's flexion plane about its metacarpal; 0: the thumb curls
          toward the pads of the index and middle fingers), mcp flexion, ip flexion
    5-20  index, middle, ring, little: abduction, mcp, pip, dip flexion (4 each)
Joints come out in fhtp.runtime.skeleton's order (wrist, then thumb..little, each
MCP, PIP, DIP, TIP); the thumb's "MCP" is its base near the wrist (anatomically the CMC).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

POSE_DIM = 21
THUMB = slice(0, 5)
FINGER_NAMES = ("index", "middle", "ring", "little")


def finger_slice(finger: int) -> slice:
    """Angles of finger 1..4 (index..little) in the pose vector: abd, mcp, pip, dip."""
    return slice(5 + 4 * (finger - 1), 9 + 4 * (finger - 1))


# Joint limits, (POSE_DIM, 2).
_THUMB_LIMITS = [(-0.2, 1.5), (-0.3, 1.45), (-0.8, 0.8), (-0.35, 1.1), (-0.45, 1.5)]
_FINGER_LIMITS = [(-0.38, 0.38), (-0.5, 1.65), (-0.05, 1.9), (-0.12, 1.45)]
POSE_LIMITS = np.array(_THUMB_LIMITS + _FINGER_LIMITS * 4, dtype=np.float64)

# Reference (average adult) geometry, metres. MCP bases in the hand frame.
_FINGER_BASES = np.array([[0.022, 0.082, 0.000], [0.002, 0.086, 0.000],
                          [-0.016, 0.080, 0.002], [-0.031, 0.070, 0.006]])
_FINGER_SPLAY = np.array([0.10, 0.0, -0.09, -0.20])  # rest direction in the palm plane, rad toward +x
_FINGER_BONES = np.array([[0.041, 0.024, 0.021], [0.046, 0.028, 0.022],
                          [0.043, 0.027, 0.022], [0.034, 0.020, 0.019]])
_THUMB_BASE = np.array([0.021, 0.021, 0.010])
_THUMB_BONES = np.array([0.043, 0.032, 0.028])  # base->MCP, MCP->IP, IP->tip
# Capsule radii per bone (proximal, middle, distal) for thumb and fingers, metres.
_BONE_RADII = np.array([[0.0115, 0.0100, 0.0090], [0.0092, 0.0084, 0.0076], [0.0096, 0.0088, 0.0080],
                        [0.0092, 0.0084, 0.0077], [0.0082, 0.0074, 0.0068]])


@dataclass(frozen=True)
class HandShape:
    """One subject's hand: a global scale and per-bone length factors."""

    scale: float = 1.0
    bone_factors: np.ndarray = None  # (5, 3): thumb, index..little; proximal..distal
    base_factors: np.ndarray = None  # (5,): palm size per ray

    @staticmethod
    def sample(rng: np.random.Generator) -> "HandShape":
        scale = float(np.clip(rng.normal(1.0, 0.07), 0.84, 1.16))
        return HandShape(scale=scale, bone_factors=rng.normal(1.0, 0.035, size=(5, 3)).clip(0.9, 1.1),
                         base_factors=rng.normal(1.0, 0.03, size=5).clip(0.92, 1.08))

    def bones(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        bf = self.bone_factors if self.bone_factors is not None else np.ones((5, 3))
        pf = self.base_factors if self.base_factors is not None else np.ones(5)
        thumb_base = _THUMB_BASE * pf[0] * self.scale
        thumb_bones = _THUMB_BONES * bf[0] * self.scale
        bases = _FINGER_BASES * pf[1:, None] * self.scale
        bones = _FINGER_BONES * bf[1:] * self.scale
        return thumb_base, thumb_bones, bases, bones

    def radii(self) -> np.ndarray:
        """(5, 3) capsule radii in metres, thumb first."""
        return _BONE_RADII * self.scale


def clip_pose(pose: np.ndarray) -> np.ndarray:
    """Clamp angles (..., POSE_DIM) to the joint limits."""
    return np.clip(pose, POSE_LIMITS[:, 0], POSE_LIMITS[:, 1])


def forward_kinematics(pose: np.ndarray, shape: HandShape, left: bool = False) -> np.ndarray:
    """Joint positions in the hand frame.

    pose: (..., POSE_DIM) radians. Returns (..., 21, 3) metres in the skeleton order.
    """
    pose = np.asarray(pose, dtype=np.float64)
    lead = pose.shape[:-1]
    p = pose.reshape(-1, POSE_DIM)
    n = p.shape[0]
    thumb_base, thumb_bones, bases, bones = shape.bones()
    out = np.zeros((n, 21, 3))
    ex, ey, ez = np.eye(3)

    # Thumb: a metacarpal direction from yaw and pitch; MCP and IP flexion curl it toward
    # the pads of the index and middle fingers (opposition), the plane turned about the
    # metacarpal by roll.
    yaw, pitch, roll, mcp, ip = (p[:, i] for i in range(5))
    d_m = (np.cos(pitch)[:, None] * (np.sin(yaw)[:, None] * ex + np.cos(yaw)[:, None] * ey)
           + np.sin(pitch)[:, None] * ez)
    out[:, 1] = thumb_base
    out[:, 2] = out[:, 1] + thumb_bones[0] * d_m
    pads = np.array([0.0, 0.095, 0.045]) * shape.scale
    w0 = pads - out[:, 2]
    w0 = w0 - (w0 * d_m).sum(-1, keepdims=True) * d_m
    w0 /= np.linalg.norm(w0, axis=-1, keepdims=True).clip(1e-9)
    b = np.cross(d_m, w0)
    w = np.cos(roll)[:, None] * w0 + np.sin(roll)[:, None] * b
    a1 = mcp[:, None]
    a2 = (mcp + ip)[:, None]
    out[:, 3] = out[:, 2] + thumb_bones[1] * (np.cos(a1) * d_m + np.sin(a1) * w)
    out[:, 4] = out[:, 3] + thumb_bones[2] * (np.cos(a2) * d_m + np.sin(a2) * w)

    # Fingers: planar flexion chains toward the palm (+z) from a splayed base direction.
    for f in range(4):
        abd, f1, f2, f3 = (p[:, 5 + 4 * f + i] for i in range(4))
        ang = (_FINGER_SPLAY[f] + abd)[:, None]
        d0 = np.sin(ang) * ex + np.cos(ang) * ey
        j = 5 + 4 * f
        out[:, j] = bases[f]
        cum = np.zeros(n)
        for b, theta in enumerate((f1, f2, f3)):
            cum = cum + theta
            c = cum[:, None]
            out[:, j + b + 1] = out[:, j + b] + bones[f, b] * (np.cos(c) * d0 + np.sin(c) * ez)
    if left:
        out[..., 0] *= -1.0
    return out.reshape(*lead, 21, 3)


def palm_centre(shape: HandShape) -> np.ndarray:
    """A point in the middle of the palm surface (hand frame, metres)."""
    _, _, bases, _ = shape.bones()
    return np.array([0.0, 0.6 * bases[1, 1], 0.0])


def rotation_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: rotation about a unit axis by angle (radians), (3, 3)."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / max(np.linalg.norm(axis), 1e-12)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def frame_from_axes(x: np.ndarray | None = None, y: np.ndarray | None = None, z: np.ndarray | None = None,
                    keep: str | None = None) -> np.ndarray:
    """A rotation (columns = axes) from two given axes; `keep` ("x", "y" or "z"; default the
    first given in x, y, z order) is kept exactly, the other is made orthogonal to it."""
    given = [(i, np.asarray(v, dtype=np.float64)) for i, v in enumerate((x, y, z)) if v is not None]
    if len(given) < 2:
        raise ValueError("frame_from_axes needs two axes")
    if keep is not None:
        given.sort(key=lambda g: g[0] != "xyz".index(keep))
    (i, a), (j, b) = given[:2]
    a = a / np.linalg.norm(a)
    b = b - (b @ a) * a
    nb = np.linalg.norm(b)
    if nb < 1e-9:  # parallel: pick any perpendicular
        b = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        nb = np.linalg.norm(b)
    b = b / nb
    cols = [None, None, None]
    cols[i], cols[j] = a, b
    k = 3 - i - j
    # Right-handed: x = y × z, y = z × x, z = x × y.
    if k == 0:
        cols[0] = np.cross(cols[1], cols[2])
    elif k == 1:
        cols[1] = np.cross(cols[2], cols[0])
    else:
        cols[2] = np.cross(cols[0], cols[1])
    return np.stack(cols, axis=1)
