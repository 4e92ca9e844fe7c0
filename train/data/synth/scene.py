"""Simulating one sequence: subject, camera with head jitter, hands, object, per-frame labels.

World frame: the table top is z = 0, +x right, +y away from the viewer, +z up (metres).
The camera is an egocentric pinhole (OpenCV axes: x right, y down, z forward) above and
behind the table, looking down at the workspace, with smooth head jitter.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .actions import REST_TYPES, ActionSpec
from .hand import POSE_DIM, HandShape, clip_pose, forward_kinematics, frame_from_axes, rotation_matrix
from .objects import ObjectInstance, sample_object
from .poses import Grip, dynamic_pose, fit_grip, oscillation, spec

FPS = 30.0
SKIN_TONES = ((236, 192, 164), (224, 172, 138), (203, 145, 110), (176, 120, 86), (141, 94, 64), (102, 68, 48))
SLEEVES = ((40, 40, 45), (30, 50, 110), (120, 30, 30), (200, 200, 195), (60, 90, 60), (90, 90, 100), (150, 120, 80))


@dataclass
class Subject:
    index: int  # 1-based
    shape: HandShape
    skin: tuple[int, int, int]
    sleeve: tuple[int, int, int]
    speed: float  # >1: faster movements
    style: np.ndarray  # (POSE_DIM,) a personal offset on every hand type
    camera_offset: np.ndarray  # (3,) where this subject's head sits

    @staticmethod
    def sample(index: int, rng: np.random.Generator, tone: int) -> "Subject":
        """A subject whose skin is SKIN_TONES[tone] (jittered); everything else from rng."""
        rng.integers(len(SKIN_TONES))  # drawn and unused: the draws after it stay those of a tree with random tones
        skin = np.asarray(SKIN_TONES[tone], float) + rng.normal(0, 8, 3)
        return Subject(index=index, shape=HandShape.sample(rng), skin=tuple(int(v) for v in skin.clip(0, 255)),
                       sleeve=SLEEVES[int(rng.integers(len(SLEEVES)))], speed=float(rng.uniform(0.82, 1.22)),
                       style=rng.normal(0, 0.04, POSE_DIM), camera_offset=rng.normal(0, [0.015, 0.02, 0.02]))


@dataclass
class HandTrack:
    left: bool
    present: bool  # annotated in this sequence (a hand that exists, in view or not)
    joints_w: np.ndarray  # (T, 21, 3) world metres
    rot: np.ndarray  # (T, 3, 3) hand frame -> world
    wrist: np.ndarray  # (T, 3)
    types: list[str]  # per frame, before the visibility check
    radii: np.ndarray  # (5, 3) capsule radii
    skin: tuple[int, int, int]
    sleeve: tuple[int, int, int]


@dataclass
class ObjectTrack:
    inst: ObjectInstance
    rot: np.ndarray  # (T, 3, 3) object frame -> world
    pos: np.ndarray  # (T, 3)
    part_rot: np.ndarray  # (T, 3, 3) the movable part's own pose (object frame of that part -> world)
    part_pos: np.ndarray  # (T, 3)
    scale: np.ndarray  # (T, 3) squeeze deformation in the object frame


@dataclass
class CameraTrack:
    rot_wc: np.ndarray  # (T, 3, 3) camera -> world
    centre: np.ndarray  # (T, 3) world metres

    def to_camera(self, points_w: np.ndarray) -> np.ndarray:
        """(T, ..., 3) world -> camera, metres."""
        T = points_w.shape[0]
        flat = points_w.reshape(T, -1, 3) - self.centre[:, None]
        return np.einsum("tji,tnj->tni", self.rot_wc, flat).reshape(points_w.shape)


@dataclass
class SequenceSim:
    action: ActionSpec
    subject: Subject
    num_frames: int
    camera: CameraTrack
    hands: tuple[HandTrack, HandTrack]  # left, right
    obj: ObjectTrack
    phases: list[tuple[str, int, int]]  # (name, first frame, end frame exclusive)
    grasp_types: tuple[str, str]  # the sequence's grasp and manipulation types (right hand)


# ---------------------------------------------------------------- small maths
def min_jerk(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s ** 3 * (10 - 15 * s + 6 * s * s)


def rot_log(R: np.ndarray) -> np.ndarray:
    """Axis-angle vector of a rotation matrix."""
    c = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    a = np.arccos(c)
    if a < 1e-8:
        return np.zeros(3)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if np.pi - a < 1e-5:  # near pi: from the symmetric part
        w = np.sqrt(np.clip((np.diag(R) + 1) / 2, 0, None))
        w *= np.sign(v + 1e-12)
        return w * a
    return v / (2 * np.sin(a)) * a


def rot_exp(v: np.ndarray) -> np.ndarray:
    a = float(np.linalg.norm(v))
    return np.eye(3) if a < 1e-12 else rotation_matrix(v / a, a)


def slerp(R0: np.ndarray, R1: np.ndarray, s: float) -> np.ndarray:
    return R0 @ rot_exp(s * rot_log(R0.T @ R1))


def smooth_noise(rng: np.random.Generator, n: int, dims: int, sigma_frames: float, std: float) -> np.ndarray:
    """Low-pass filtered Gaussian noise, (n, dims), unit std scaled to std."""
    pad = int(3 * sigma_frames) + 1
    white = rng.normal(0, 1, (n + 2 * pad, dims))
    k = np.exp(-0.5 * (np.arange(-pad, pad + 1) / sigma_frames) ** 2)
    k /= np.sqrt((k ** 2).sum())
    out = np.stack([np.convolve(white[:, d], k, mode="valid") for d in range(dims)], axis=1)
    return out[:n] * std


def choose(rng: np.random.Generator, options) -> str:
    names = [o[0] for o in options]
    w = np.array([o[1] for o in options], float)
    return names[int(rng.choice(len(names), p=w / w.sum()))]


# ---------------------------------------------------------------- camera
def camera_track(rng: np.random.Generator, subject: Subject, n: int) -> CameraTrack:
    centre0 = np.array([0.02, -0.27, 0.39]) + subject.camera_offset + rng.normal(0, [0.01, 0.01, 0.01])
    target = np.array([0.0, 0.09, 0.05]) + rng.normal(0, [0.02, 0.015, 0.0])
    z = target - centre0
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R0 = np.stack([x, y, z], axis=1)
    # Head jitter: smooth small rotations (about 1 degree) and translations (about 5 mm).
    ang = smooth_noise(rng, n, 3, sigma_frames=7.0, std=np.deg2rad(0.9)) + smooth_noise(rng, n, 3, 2.0, np.deg2rad(0.15))
    rots = np.stack([R0 @ rot_exp(a) for a in ang])
    centres = centre0 + smooth_noise(rng, n, 3, 9.0, 0.005)
    return CameraTrack(rot_wc=rots, centre=centres)


# ---------------------------------------------------------------- hand placement
def hand_rotation(grip: Grip, target_axis: np.ndarray, approach: np.ndarray, from_top: bool, left: bool) -> np.ndarray:
    """Hand frame -> world for a grip on a part with axis target_axis, approached along approach."""
    up = np.array([0.0, 0.0, 1.0])
    kind = grip.spec.grip
    if kind == "wrap":
        x = target_axis.copy()
        # Thumb (at +x for a right hand, -x for a left one) up or away from the viewer.
        ref = up if abs(x @ up) > 0.5 else np.array([0.0, 1.0, 0.0])
        if (x @ ref < 0) != left:
            x = -x
        z = -up if from_top else approach
        return frame_from_axes(x=x, z=z)
    if kind == "point":
        y = approach * np.cos(0.6) - up * np.sin(0.6)
        return frame_from_axes(y=y, z=-up)
    # tips / palm / none: from above, fingers along the approach (or across a lying stick).
    if from_top:
        if abs(target_axis @ up) < 0.5:  # a lying part: fingers across it
            y = np.cross(up, target_axis)
            if y @ approach < 0:
                y = -y
        else:
            y = approach
        if kind == "tips":  # the palm faces down and forward: fingertips reach the part from the near side
            z = -up * np.cos(0.75) + y * np.sin(0.75)
            return frame_from_axes(z=z, y=y, keep="z")
        R = frame_from_axes(z=-up, y=y)
        return rotation_matrix(R[:, 0], 0.08) @ R
    return frame_from_axes(y=up, z=approach)


def align_wrist(R: np.ndarray, anchor: np.ndarray, axis: np.ndarray, approach: np.ndarray) -> np.ndarray:
    """Turn the grip about `axis` (through the grip point) so that the wrist lies on the side
    the hand comes from: the wrist offset -R @ anchor, seen along axis, points against approach."""
    axis = axis / np.linalg.norm(axis)

    def flat(v):
        v = v - (v @ axis) * axis
        n = np.linalg.norm(v)
        return v / n if n > 1e-6 else None

    w, a = flat(-R @ anchor), flat(-approach)
    if w is None or a is None:
        return R
    ang = np.arctan2(np.cross(w, a) @ axis, w @ a)
    return rotation_matrix(axis, ang) @ R


def rest_pose(rng: np.random.Generator, left: bool, in_view: bool) -> tuple[np.ndarray, np.ndarray]:
    side = -1.0 if left else 1.0
    if in_view:
        p = np.array([side * rng.uniform(0.10, 0.17), rng.uniform(-0.09, -0.03), rng.uniform(0.015, 0.05)])
    else:  # below the bottom edge of the view, near the body
        p = np.array([side * rng.uniform(0.12, 0.22), rng.uniform(-0.30, -0.24), rng.uniform(0.02, 0.08)])
    y = np.array([-side * rng.uniform(0.15, 0.5), 1.0, 0.0])
    y /= np.linalg.norm(y)
    tilt = rng.uniform(-0.25, 0.25)  # roll of the palm about the fingers
    R = frame_from_axes(y=y, z=np.array([0.0, 0.0, -1.0]))
    R = rotation_matrix(y, tilt) @ R
    return R, p - R @ np.array([0.0, 0.06, 0.02])  # the palm rests on the table: wrist a bit up


# ---------------------------------------------------------------- the simulation
def simulate_sequence(action: ActionSpec, subject: Subject, rng: np.random.Generator) -> SequenceSim:
    """Draw one sequence of `action` by `subject` (both hands; the FPHA layout annotates only
    the right one). All randomness comes from rng."""
    obj = sample_object(action.object, rng)
    speed = subject.speed * rng.uniform(0.9, 1.1)

    def dur(lo: float, hi: float) -> int:
        return max(3, int(round(rng.uniform(lo, hi) * FPS / speed)))

    phase_lengths = [("idle", dur(0.15, 0.5)), ("reach", dur(0.5, 0.85)), ("close", dur(0.25, 0.45)),
                     ("manipulate", dur(*action.manipulate_s)), ("open", dur(0.25, 0.4)), ("retreat", dur(0.4, 0.8))]
    phases, t = [], 0
    for name, n in phase_lengths:
        phases.append((name, t, t + n))
        t += n
    n_frames = t
    P = {name: (a, b) for name, a, b in phases}

    # Object placement: on the table in front, within view.
    o_pos = np.array([rng.uniform(-0.08, 0.08), rng.uniform(0.0, 0.1), 0.0])
    o_rot = rotation_matrix([0, 0, 1], rng.uniform(-np.pi, np.pi) if obj.kind not in ("mug",) else rng.uniform(-0.6, 0.6))
    if obj.kind == "stick":  # lying pens point mostly across the view
        o_rot = rotation_matrix([0, 0, 1], rng.uniform(-0.5, 0.5))

    grasp_name = choose(rng, action.grasp)
    manip_name = choose(rng, action.manipulate) if action.manipulate else grasp_name
    g_spec, m_spec = spec(grasp_name), spec(manip_name)

    # The movable part (cap, lid) and where it starts.
    cap_idx = next((i for i, p in enumerate(obj.parts) if p.movable), None)
    cap_home = obj.parts[cap_idx].centre.copy() if cap_idx is not None else None
    cap_table = None
    if action.motion == "twist_on":  # the cap starts on the table, right of the object
        side = np.array([obj.footprint_m + rng.uniform(0.05, 0.08), rng.uniform(-0.03, 0.03), 0.0])
        half_h = obj.parts[cap_idx].dims[1]
        cap_table = o_pos + o_rot @ side + np.array([0, 0, half_h])

    target_name = "cap" if action.target == "cap_off" else action.target
    tgt = obj.targets[target_name]
    from_top = tgt.approach == "top"
    g_point = o_pos + o_rot @ tgt.point
    g_axis = o_rot @ tgt.axis
    if cap_table is not None:
        g_point = cap_table + (g_point - (o_pos + o_rot @ cap_home))

    right_rest_in_view = rng.random() > 0.35
    R_rest0, p_rest0 = rest_pose(rng, left=False, in_view=right_rest_in_view)
    R_rest1, p_rest1 = rest_pose(rng, left=False, in_view=rng.random() > 0.35)
    approach = g_point - p_rest0
    approach[2] = 0.0
    approach /= max(np.linalg.norm(approach), 1e-9)

    def noisy(sp, size):
        g = fit_grip(sp, subject.shape, size)
        g.pose = clip_pose(g.pose + subject.style + rng.normal(0, 0.04, POSE_DIM))
        return g

    size = tgt.size_m
    grip_g = noisy(g_spec, size)
    grip_m = noisy(m_spec, size) if m_spec is not g_spec else grip_g
    R_grasp = hand_rotation(grip_g, g_axis, approach, from_top, left=False)
    turn_axis = g_axis if grip_g.spec.grip == "wrap" else np.array([0.0, 0.0, 1.0])
    R_grasp = align_wrist(R_grasp, grip_g.anchor, turn_axis, approach)
    # Small per-sequence variation of the grasp orientation about the object axis.
    R_grasp = rotation_matrix(g_axis if grip_g.spec.grip == "wrap" else np.array([0, 0, 1.0]), rng.normal(0, 0.15)) @ R_grasp
    wrist_grasp = g_point - R_grasp @ grip_g.anchor
    back = (np.array([0, 0, 0.05]) - approach * 0.04) if from_top else (-approach * 0.07 + np.array([0, 0, 0.02]))

    rest_name = choose(rng, REST_TYPES)  # how the hand rests before and after the action
    relaxed = clip_pose(spec(rest_name).pose + subject.style + rng.normal(0, 0.04, POSE_DIM))
    open_hand = clip_pose(spec("Open Hand").pose + subject.style + rng.normal(0, 0.04, POSE_DIM))

    # --- right hand wrist path
    rot = np.zeros((n_frames, 3, 3))
    wrist = np.zeros((n_frames, 3))
    a, b = P["idle"]
    drift = smooth_noise(rng, n_frames, 3, 6.0, 0.004)
    for f in range(a, b):
        rot[f], wrist[f] = R_rest0, p_rest0
    a, b = P["reach"]
    pre = wrist_grasp + back
    for f in range(a, b):
        s = (f - a + 1) / (b - a)
        m = min_jerk(s)
        wrist[f] = p_rest0 + m * (pre - p_rest0) + np.array([0, 0, 0.05]) * np.sin(np.pi * m)
        rot[f] = slerp(R_rest0, R_grasp, min_jerk(min(1.0, s / 0.85)))
    a, b = P["close"]
    for f in range(a, b):
        s = min_jerk((f - a + 1) / (b - a))
        wrist[f] = pre + s * (wrist_grasp - pre)
        rot[f] = R_grasp

    # --- manipulation: a rigid motion about the grasp point, applied to hand and held part
    a, b = P["manipulate"]
    ctx = dict(g=g_point, obj_pos=o_pos, obj=obj, rng=rng, approach=approach, cap_home_w=(o_pos + o_rot @ cap_home) if cap_home is not None else None,
               axis=g_axis, hand_rot=R_grasp)
    u = (np.arange(b - a) + 1) / (b - a)
    t_s = np.arange(b - a) / FPS
    deltas, rots_m = MOTIONS[action.motion](u, t_s, ctx)
    drive = np.array([oscillation(grip_m.spec, ts, 0.0) for ts in t_s])
    for i, f in enumerate(range(a, b)):
        Rm = rots_m[i]
        rot[f] = Rm @ R_grasp
        wrist[f] = g_point + deltas[i] + Rm @ (wrist_grasp - g_point)
        push = grip_m.spec.wrist_push * drive[i]
        if push:
            wrist[f] += push * rot[f][:, 2]
    # --- release and retreat
    a, b = P["open"]
    R_end, w_end = rot[a - 1].copy(), wrist[a - 1].copy()
    back_end = (-R_end[:, 2]) * 0.06 + np.array([0, 0, 0.03])
    for f in range(a, b):
        s = min_jerk((f - a + 1) / (b - a))
        rot[f], wrist[f] = R_end, w_end + s * back_end
    a, b = P["retreat"]
    w0 = w_end + back_end
    for f in range(a, b):
        s = (f - a + 1) / (b - a)
        m = min_jerk(s)
        wrist[f] = w0 + m * (p_rest1 - w0)
        rot[f] = slerp(R_end, R_rest1, min_jerk(min(1.0, s / 0.8)))
    wrist += drift

    # --- right hand angles and labels
    poses = np.zeros((n_frames, POSE_DIM))
    labels: list[str] = []
    tnoise = smooth_noise(rng, n_frames, POSE_DIM, 5.0, 0.025)
    ph_phase = rng.uniform(0, 2 * np.pi)
    for f in range(n_frames):
        name = next(nm for nm, pa, pb in phases if pa <= f < pb)
        pa, pb = P[name]
        s = (f - pa + 0.5) / (pb - pa)
        if name == "idle":
            pose, lab = relaxed, rest_name
        elif name == "reach":
            w = min_jerk(s / 0.6)
            pose, lab = relaxed + w * (open_hand - relaxed), rest_name if s < 0.3 else "Open Hand"
        elif name == "close":
            w = min_jerk(s)
            pose, lab = open_hand + w * (grip_g.pose - open_hand), "Open Hand" if s < 0.5 else grasp_name
        elif name == "manipulate":
            tm = (f - pa) / FPS
            target = dynamic_pose(grip_m, tm, ph_phase) if grip_m.spec.dynamic else grip_m.pose
            w = min_jerk((f - pa + 1) / 6.0) if grip_m is not grip_g else 1.0
            pose, lab = grip_g.pose + w * (target - grip_g.pose), manip_name
        elif name == "open":
            w = min_jerk(s)
            last = poses[pa - 1]
            pose, lab = last + w * (open_hand - last), manip_name if s < 0.5 else "Open Hand"
        else:
            w = min_jerk(s / 0.5)
            pose, lab = open_hand + w * (relaxed - open_hand), "Open Hand" if s < 0.25 else rest_name
        poses[f] = pose
        labels.append(lab)
    poses = clip_pose(poses + tnoise)
    joints_local = forward_kinematics(poses, subject.shape)
    joints_w = np.einsum("tij,tnj->tni", rot, joints_local) + wrist[:, None]
    right = HandTrack(left=False, present=True, joints_w=joints_w, rot=rot, wrist=wrist, types=labels,
                      radii=subject.shape.radii(), skin=subject.skin, sleeve=subject.sleeve)

    # --- the object (and its movable part) over time
    o_rots = np.repeat(o_rot[None], n_frames, axis=0)
    o_poss = np.repeat(o_pos[None], n_frames, axis=0)
    scale = np.ones((n_frames, 3))
    if cap_idx is not None:
        home_w = o_pos + o_rot @ cap_home
        start_w = cap_table if cap_table is not None else home_w
        p_rot = np.repeat(o_rot[None], n_frames, axis=0)
        p_pos = np.repeat(start_w[None], n_frames, axis=0)
    else:
        p_rot = o_rots.copy()
        p_pos = o_poss.copy()
    held_from, held_to = P["close"][1] - 1, P["open"][0] + (P["open"][1] - P["open"][0]) // 3
    if action.holds != "none":
        # Pose of the held thing relative to the hand at the grasp.
        Rh0, wh0 = rot[held_from], wrist[held_from]
        if action.holds == "cap":
            rel_R, rel_p = Rh0.T @ p_rot[0], Rh0.T @ (p_pos[0] - wh0)
        else:
            rel_R, rel_p = Rh0.T @ o_rot, Rh0.T @ (o_pos - wh0)
        for f in range(held_from, n_frames):
            ff = min(f, held_to)
            R_now = rot[ff] @ rel_R
            p_now = wrist[ff] + rot[ff] @ rel_p
            if action.holds == "cap":
                p_rot[f], p_pos[f] = R_now, p_now
            else:
                o_rots[f], o_poss[f] = R_now, p_now
        if action.holds == "object":
            # Put down: whatever the hand carried rests where it was released (on the table).
            settle = o_poss[held_to].copy()
            settle[2] = max(0.0, settle[2])
            o_poss[held_to:] = settle
        if action.holds == "object" and cap_idx is not None:
            for f in range(n_frames):
                p_rot[f] = o_rots[f]
                p_pos[f] = o_poss[f] + o_rots[f] @ cap_home
    if action.motion == "squeeze" and obj.soft:
        a, b = P["manipulate"]
        sq = np.array([oscillation(grip_m.spec, (f - a) / FPS, ph_phase) for f in range(a, b)])
        scale[a:b] = 1.0 - 0.18 * sq[:, None] * np.array([1.0, 1.0, 0.5])
    obj_track = ObjectTrack(inst=obj, rot=o_rots, pos=o_poss, part_rot=p_rot, part_pos=p_pos, scale=scale)

    # --- the other (left) hand
    left = _left_hand(rng, subject, action, obj, o_pos, o_rot, P, n_frames)
    cam = camera_track(rng, subject, n_frames)
    return SequenceSim(action=action, subject=subject, num_frames=n_frames, camera=cam, hands=(left, right), obj=obj_track,
                       phases=phases, grasp_types=(grasp_name, manip_name))


def _left_hand(rng, subject, action, obj: ObjectInstance, o_pos, o_rot, P, n_frames) -> HandTrack:
    rest_name = choose(rng, REST_TYPES)
    relaxed = clip_pose(spec(rest_name).pose + subject.style + rng.normal(0, 0.04, POSE_DIM))
    open_hand = clip_pose(spec("Open Hand").pose + subject.style + rng.normal(0, 0.04, POSE_DIM))
    rot = np.zeros((n_frames, 3, 3))
    wrist = np.zeros((n_frames, 3))
    poses = np.zeros((n_frames, POSE_DIM))
    labels: list[str] = []
    if action.support == "hold_body":
        tgt = obj.targets["body"]
        name = choose(rng, (("Large Diameter", 0.6), ("Medium Wrap", 0.4)))
        grip = fit_grip(spec(name), subject.shape, tgt.size_m, left=True)
        grip.pose = clip_pose(grip.pose + subject.style + rng.normal(0, 0.04, POSE_DIM))
        R_rest, p_rest = rest_pose(rng, left=True, in_view=rng.random() > 0.4)
        g_point = o_pos + o_rot @ tgt.point
        approach = g_point - p_rest
        approach[2] = 0
        approach /= np.linalg.norm(approach)
        R_g = hand_rotation(grip, o_rot @ tgt.axis, approach, False, left=True)
        R_g = align_wrist(R_g, grip.anchor, o_rot @ tgt.axis, approach)
        w_g = g_point - R_g @ grip.anchor
        pre = w_g - approach * 0.07 + np.array([0, 0, 0.02])
        r0 = max(0, P["reach"][0] - int(rng.integers(0, 8)))
        r1 = P["close"][0] - int(rng.integers(0, 4))
        c1 = P["close"][1]
        o0 = P["open"][1] + int(rng.integers(0, 6))
        o1 = min(n_frames, o0 + 8)
        for f in range(n_frames):
            if f < r0:
                rot[f], wrist[f], poses[f], lab = R_rest, p_rest, relaxed, rest_name
            elif f < r1:
                s = (f - r0 + 1) / max(1, r1 - r0)
                m = min_jerk(s)
                wrist[f] = p_rest + m * (pre - p_rest) + np.array([0, 0, 0.04]) * np.sin(np.pi * m)
                rot[f] = slerp(R_rest, R_g, min_jerk(min(1.0, s / 0.85)))
                poses[f] = relaxed + min_jerk(s / 0.6) * (open_hand - relaxed)
                lab = "Open Hand" if s > 0.3 else rest_name
            elif f < c1:
                s = min_jerk((f - r1 + 1) / max(1, c1 - r1))
                wrist[f], rot[f], poses[f] = pre + s * (w_g - pre), R_g, open_hand + s * (grip.pose - open_hand)
                lab = name if s > 0.5 else "Open Hand"
            elif f < o0:
                rot[f], wrist[f], poses[f], lab = R_g, w_g, grip.pose, name
            elif f < o1:
                s = min_jerk((f - o0 + 1) / max(1, o1 - o0))
                rot[f], wrist[f] = R_g, w_g + s * (pre - w_g)
                poses[f] = grip.pose + s * (open_hand - grip.pose)
                lab = "Open Hand" if s > 0.5 else name
            else:
                s = min_jerk((f - o1 + 1) / max(1, n_frames - o1))
                rot[f], wrist[f] = slerp(R_g, R_rest, s), pre + s * (p_rest - pre)
                poses[f] = open_hand + s * (relaxed - open_hand)
                lab = rest_name if s > 0.3 else "Open Hand"
            labels.append(lab)
    else:
        in_view = rng.random() > 0.5
        R_rest, p_rest = rest_pose(rng, left=True, in_view=in_view)
        flat = rng.random() < 0.4
        base = open_hand if flat else relaxed
        for f in range(n_frames):
            rot[f], wrist[f], poses[f] = R_rest, p_rest, base
            labels.append("Open Hand" if flat else rest_name)
    wrist = wrist + smooth_noise(rng, n_frames, 3, 6.0, 0.003)
    poses = clip_pose(poses + smooth_noise(rng, n_frames, POSE_DIM, 5.0, 0.02))
    joints_local = forward_kinematics(poses, subject.shape, left=True)
    joints_w = np.einsum("tij,tnj->tni", rot, joints_local) + wrist[:, None]
    return HandTrack(left=True, present=True, joints_w=joints_w, rot=rot, wrist=wrist, types=labels,
                     radii=subject.shape.radii(), skin=subject.skin, sleeve=subject.sleeve)


# ---------------------------------------------------------------- motions
# Each returns (deltas (n, 3) world metres, rotations (n, 3, 3)) for manipulation progress u
# in (0, 1] and time t_s: the hand and the held part move rigidly about the grasp point.
def _still(n):
    return np.zeros((n, 3)), np.repeat(np.eye(3)[None], n, axis=0)


def _twist(u, t_s, ctx, on: bool):
    n = len(u)
    rng = ctx["rng"]
    axis = ctx["axis"]
    freq = rng.uniform(0.9, 1.3)
    amp = rng.uniform(0.35, 0.55)
    roll = amp * (0.5 - 0.5 * np.cos(2 * np.pi * freq * t_s))
    d = np.zeros((n, 3))
    g = ctx["g"]
    home = ctx["cap_home_w"]
    if on:  # from the table: lift, carry over the object, lower, then twist down
        lift = np.array([0, 0, 0.05])
        above = home - g + np.array([0, 0, 0.012])
        for i, x in enumerate(u):
            if x < 0.15:
                d[i] = lift * min_jerk(x / 0.15)
            elif x < 0.35:
                m = min_jerk((x - 0.15) / 0.2)
                d[i] = lift + m * (above + np.array([0, 0, 0.03]) - lift)
            elif x < 0.45:
                m = min_jerk((x - 0.35) / 0.1)
                d[i] = above + np.array([0, 0, 0.03]) * (1 - m)
            else:
                d[i] = above * (1 - 0.0) - np.array([0, 0, 0.012]) * min_jerk((x - 0.45) / 0.55)
        roll = np.where(u > 0.45, roll, 0.0)
    else:  # twist, rise on the thread, lift off and set the cap down beside the object
        side = np.cross(axis, ctx["approach"])
        side = side / max(np.linalg.norm(side), 1e-9)
        out = -side * rng.uniform(0.07, 0.1) + np.array([0, 0, 0])
        table = np.array([0, 0, -(g[2] - 0.012)])
        for i, x in enumerate(u):
            if x < 0.65:
                d[i] = np.array([0, 0, 0.008]) * x / 0.65
            elif x < 0.8:
                d[i] = np.array([0, 0, 0.008 + 0.04 * min_jerk((x - 0.65) / 0.15)])
            else:
                m = min_jerk((x - 0.8) / 0.2)
                d[i] = np.array([0, 0, 0.048]) + m * (out + table - np.array([0, 0, 0.048]))
        roll = np.where(u < 0.65, roll, roll[np.searchsorted(u, 0.65) - 1] if np.any(u < 0.65) else 0.0)
    rots = np.stack([rotation_matrix(axis, r) for r in roll])
    return d, rots


def _pour(u, t_s, ctx):
    rng = ctx["rng"]
    n = len(u)
    lift = np.array([rng.uniform(-0.06, -0.02), rng.uniform(-0.01, 0.03), rng.uniform(0.04, 0.08)])
    tilt_axis = np.array([0.0, 1.0, 0.0])
    tilt_max = rng.uniform(1.5, 1.9)
    d = np.zeros((n, 3))
    ang = np.zeros(n)
    for i, x in enumerate(u):
        up = min_jerk(x / 0.2) - min_jerk((x - 0.85) / 0.15)
        d[i] = lift * up
        ang[i] = tilt_max * (min_jerk((x - 0.2) / 0.25) - min_jerk((x - 0.65) / 0.2))
        ang[i] += 0.05 * np.sin(2 * np.pi * 1.5 * t_s[i]) * (0.45 < x < 0.65)
    rots = np.stack([rotation_matrix(tilt_axis, -a) for a in ang])
    return d, rots


def _drink(u, t_s, ctx):
    rng = ctx["rng"]
    n = len(u)
    g = ctx["g"]
    mouth = np.array([rng.uniform(-0.02, 0.04), -0.36, 0.26])  # below and behind the camera
    d = np.zeros((n, 3))
    ang = np.zeros(n)
    for i, x in enumerate(u):
        m = min_jerk(x / 0.4) - min_jerk((x - 0.55) / 0.4)
        d[i] = m * (mouth - g)
        ang[i] = 0.9 * (min_jerk((x - 0.25) / 0.2) - min_jerk((x - 0.55) / 0.15))
    rots = np.stack([rotation_matrix([1.0, 0, 0], -a) for a in ang])
    return d, rots


def _squeeze(u, t_s, ctx):
    n = len(u)
    d = np.zeros((n, 3))
    h = ctx["rng"].uniform(0.03, 0.07)
    for i, x in enumerate(u):
        d[i] = np.array([0, 0, h]) * (min_jerk(x / 0.15) - min_jerk((x - 0.85) / 0.15))
    return d, np.repeat(np.eye(3)[None], n, axis=0)


def _stroke(u, t_s, ctx, in_place: bool = False):
    rng = ctx["rng"]
    n = len(u)
    ang = rng.uniform(-np.pi, np.pi)
    direction = np.array([np.cos(ang), np.sin(ang) * 0.6, 0.0])
    amp = rng.uniform(0.015, 0.03) if in_place else rng.uniform(0.04, 0.07)
    freq = rng.uniform(0.8, 1.3)
    ramp = np.clip(np.minimum(u / 0.1, (1 - u) / 0.1), 0, 1)
    d = (amp * np.sin(2 * np.pi * freq * t_s) * ramp)[:, None] * direction
    return d, np.repeat(np.eye(3)[None], n, axis=0)


def _write(u, t_s, ctx):
    rng = ctx["rng"]
    n = len(u)
    tilt_axis = np.cross([0, 0, 1.0], ctx["axis"])
    tilt_axis /= max(np.linalg.norm(tilt_axis), 1e-9)
    tilt = rng.uniform(0.6, 0.9)
    d = np.zeros((n, 3))
    ang = np.zeros(n)
    line = np.array([rng.uniform(0.03, 0.05), rng.uniform(-0.01, 0.01), 0])
    for i, x in enumerate(u):
        up = min_jerk(x / 0.15) - min_jerk((x - 0.85) / 0.15)
        ang[i] = tilt * up
        loops = np.array([0.008 * np.cos(2 * np.pi * 2.2 * t_s[i]), 0.005 * np.sin(2 * np.pi * 4.4 * t_s[i]), 0.0])
        d[i] = np.array([0, 0, 0.035]) * up + (loops + line * x) * (0.15 < x < 0.85)
    rots = np.stack([rotation_matrix(tilt_axis, a) for a in ang])
    return d, rots


def _carry(u, t_s, ctx):
    rng = ctx["rng"]
    n = len(u)
    lift = np.array([0, 0, rng.uniform(0.05, 0.1)])
    move = np.array([rng.uniform(-0.08, 0.06), rng.uniform(-0.04, 0.05), 0.0])
    turn_axis = ctx["hand_rot"][:, 1]
    turn = rng.uniform(-0.5, 0.5)
    d = np.zeros((n, 3))
    ang = np.zeros(n)
    for i, x in enumerate(u):
        d[i] = lift * (min_jerk(x / 0.3) - min_jerk((x - 0.7) / 0.3)) + move * min_jerk((x - 0.4) / 0.5)
        ang[i] = turn * (min_jerk((x - 0.2) / 0.2) - min_jerk((x - 0.55) / 0.2))
    rots = np.stack([rotation_matrix(turn_axis, a) for a in ang])
    return d, rots


def _spray(u, t_s, ctx):
    rng = ctx["rng"]
    n = len(u)
    lift = np.array([rng.uniform(-0.04, 0.02), rng.uniform(-0.02, 0.02), rng.uniform(0.0, 0.04)])
    yaw = rng.uniform(-0.5, 0.5)
    pitch = rng.uniform(0.15, 0.35)
    d = np.zeros((n, 3))
    rots = np.zeros((n, 3, 3))
    for i, x in enumerate(u):
        m = min_jerk(x / 0.25) - min_jerk((x - 0.8) / 0.2)
        d[i] = lift * m
        rots[i] = rotation_matrix([0, 0, 1.0], yaw * m) @ rotation_matrix([1.0, 0, 0], pitch * m)
    return d, rots


def _poke(u, t_s, ctx):
    rng = ctx["rng"]
    n = len(u)
    walk = smooth_noise(rng, n, 2, 8.0, 0.008)
    d = np.concatenate([walk, np.zeros((n, 1))], axis=1)
    return d, np.repeat(np.eye(3)[None], n, axis=0)


MOTIONS = {
    "twist_off": lambda u, t, c: _twist(u, t, c, on=False),
    "twist_on": lambda u, t, c: _twist(u, t, c, on=True),
    "pour": _pour,
    "drink": _drink,
    "squeeze": _squeeze,
    "stroke": _stroke,
    "stroke_in_place": lambda u, t, c: _stroke(u, t, c, in_place=True),
    "write": _write,
    "carry": _carry,
    "spray": _spray,
    "poke": _poke,
}
