"""OpenCV rendering of a simulated sequence: textured table and wall, shaded primitive
objects with soft shadows, skin-toned capsule hands drawn far to near, lighting,
defocus and motion blur, sensor noise and vignetting.

Everything is drawn at the output size with intrinsics scaled to it, so a smaller frame
is the same picture at a lower resolution (up to anti-aliasing).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .objects import Part
from .scene import SequenceSim

SHIFT = 4  # sub-pixel bits for cv2 drawing
ONE = 1 << SHIFT
TABLE_X = (-0.6, 0.6)
TABLE_Y = (-0.24, 0.75)
TEX_W, TEX_H = 1024, 848


@dataclass
class Lighting:
    direction: np.ndarray  # (3,) world, unit, toward the light
    ambient: float
    diffuse: float
    tint: np.ndarray  # (3,) RGB gain
    shadow: float  # darkening under objects, 0..1


def _noise(rng: np.random.Generator, h: int, w: int, cells: int) -> np.ndarray:
    """Smooth value noise in [0, 1], (h, w) float32."""
    small = rng.random((max(2, cells * h // max(h, w)), max(2, cells * w // max(h, w)))).astype(np.float32)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC).clip(0, 1)


def _fbm(rng, h, w, octaves=(4, 12, 40)) -> np.ndarray:
    out = np.zeros((h, w), np.float32)
    amp, tot = 1.0, 0.0
    for c in octaves:
        out += amp * _noise(rng, h, w, c)
        tot += amp
        amp *= 0.5
    return out / tot


def table_texture(rng: np.random.Generator) -> np.ndarray:
    """(TEX_H, TEX_W, 3) uint8 RGB: wood, cloth, laminate or stone, with some clutter."""
    h, w = TEX_H, TEX_W
    style = int(rng.integers(4))
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    if style == 0:  # wood: grain along x
        base = np.array(rng.choice([(150, 100, 60), (185, 140, 95), (120, 80, 50), (205, 170, 120)]), np.float32)
        warp = _fbm(rng, h, w, (3, 9)) * 40.0
        grain = 0.5 + 0.5 * np.sin((yy / rng.uniform(5, 12) + warp) * 1.3)
        fine = _noise(rng, h, w, 200)
        shade = 0.78 + 0.16 * grain + 0.08 * fine
        img = base[None, None] * shade[..., None]
        # planks
        plank = int(rng.uniform(120, 260))
        for y0 in range(int(rng.uniform(0, plank)), h, plank):
            img[max(0, y0 - 1):y0 + 1] *= 0.55
    elif style == 1:  # cloth: two-colour plaid
        c1 = np.array(rng.choice([(200, 60, 60), (60, 90, 160), (70, 140, 90), (220, 200, 160)]), np.float32)
        c2 = np.array(rng.choice([(240, 240, 235), (40, 40, 50), (230, 210, 120)]), np.float32)
        p = rng.uniform(30, 70)
        sx = (np.sin(xx * np.pi / p) > 0.3).astype(np.float32)
        sy = (np.sin(yy * np.pi / p) > 0.3).astype(np.float32)
        m = 0.5 * (sx + sy)
        img = c1[None, None] * (1 - m[..., None]) + c2[None, None] * m[..., None]
        weave = 0.9 + 0.1 * _noise(rng, h, w, 300)
        img *= weave[..., None]
    elif style == 2:  # laminate: flat colour, speckles
        base = np.array(rng.choice([(225, 225, 220), (190, 195, 200), (90, 95, 100), (235, 225, 200), (160, 170, 150)]), np.float32)
        img = base[None, None] * (0.9 + 0.1 * _fbm(rng, h, w, (6, 60, 250))[..., None])
    else:  # stone
        base = np.array(rng.choice([(200, 200, 195), (120, 115, 110), (225, 215, 200)]), np.float32)
        veins = np.abs(np.sin((_fbm(rng, h, w, (3, 8, 20)) * 12.0)))
        img = base[None, None] * (0.75 + 0.25 * veins[..., None]) * (0.92 + 0.08 * _noise(rng, h, w, 200)[..., None])
    img = img.clip(0, 255).astype(np.uint8)
    # Clutter: papers, coasters, a notebook, away from the middle of the workspace.
    for _ in range(int(rng.integers(1, 5))):
        cx, cy = int(rng.uniform(0, w)), int(rng.uniform(0, h))
        if abs(cx - w / 2) < 170 and abs(cy - h * 0.55) < 170:
            continue
        kind = int(rng.integers(3))
        col = tuple(int(v) for v in rng.integers(40, 250, 3))
        if kind == 0:
            sz = (int(rng.uniform(60, 130)), int(rng.uniform(80, 170)))
            box = cv2.boxPoints(((cx, cy), sz, float(rng.uniform(0, 180)))).astype(np.int32)
            cv2.fillConvexPoly(img, box, (240, 240, 235), cv2.LINE_AA)
            for k in range(6):
                t = 0.2 + 0.1 * k
                a, b = box[0] + t * (box[3] - box[0]), box[1] + t * (box[2] - box[1])
                cv2.line(img, tuple(int(v) for v in a + 0.15 * (b - a)), tuple(int(v) for v in b - 0.15 * (b - a)), (90, 90, 100), 1, cv2.LINE_AA)
        elif kind == 1:
            cv2.circle(img, (cx, cy), int(rng.uniform(30, 55)), col, -1, cv2.LINE_AA)
        else:
            box = cv2.boxPoints(((cx, cy), (int(rng.uniform(120, 200)), int(rng.uniform(90, 140))), float(rng.uniform(0, 180))))
            cv2.fillConvexPoly(img, box.astype(np.int32), col, cv2.LINE_AA)
    return img


def wall_texture(rng: np.random.Generator) -> np.ndarray:
    h, w = 256, 512
    base = np.array(rng.choice([(225, 222, 210), (200, 210, 220), (190, 180, 170), (235, 235, 235), (170, 185, 170)]), np.float32)
    g = np.linspace(0.85, 1.05, h, dtype=np.float32)[::-1, None, None]
    img = base[None, None] * g * (0.95 + 0.05 * _noise(rng, h, w, 60)[..., None])
    img = img.clip(0, 255).astype(np.uint8)
    if rng.random() < 0.5:  # a cupboard or poster
        x0, y0 = int(rng.uniform(0, w - 150)), int(rng.uniform(0, h - 120))
        col = tuple(int(v) for v in rng.integers(60, 230, 3))
        cv2.rectangle(img, (x0, y0), (x0 + int(rng.uniform(60, 150)), y0 + int(rng.uniform(60, 120))), col, -1)
    return img


class SequenceRenderer:
    """Renders the frames of one SequenceSim at (width, height) with intrinsics K (3, 3)."""

    def __init__(self, sim: SequenceSim, K: np.ndarray, width: int, height: int, rng: np.random.Generator,
                 texture_rng: np.random.Generator | None = None):
        """rng: lighting, blur and noise; texture_rng (default rng): the table and wall."""
        self.sim, self.K, self.w, self.h = sim, np.asarray(K, np.float64), int(width), int(height)
        texture_rng = texture_rng if texture_rng is not None else rng
        self.scale = self.w / 480.0
        d = np.array([rng.uniform(-0.8, 0.8), rng.uniform(-0.6, 0.8), 1.0])
        self.light = Lighting(direction=d / np.linalg.norm(d), ambient=rng.uniform(0.38, 0.55), diffuse=rng.uniform(0.5, 0.72),
                              tint=np.array([rng.uniform(0.92, 1.08), 1.0, rng.uniform(0.88, 1.08)]), shadow=rng.uniform(0.3, 0.5))
        exposure = rng.uniform(0.82, 1.12)
        self.exposure = exposure
        gain = (self.light.tint * exposure * (self.light.ambient + self.light.diffuse * 0.8)).astype(np.float32)
        self.table = (table_texture(texture_rng).astype(np.float32) * gain).clip(0, 255).astype(np.uint8)
        self.wall = (wall_texture(texture_rng).astype(np.float32) * gain * 0.9).clip(0, 255).astype(np.uint8)
        self.table_far = float(texture_rng.uniform(0.42, 0.7))
        self.blur_sigma = float(rng.choice([0.0, 0.0, rng.uniform(0.4, 1.1)])) * self.scale
        self.noise_std = float(rng.uniform(1.0, 4.0))
        noise = rng.normal(0, self.noise_std, (self.h + 16, self.w + 16, 3))
        self.noise_pos = noise.clip(0, 255).astype(np.uint8)
        self.noise_neg = (-noise).clip(0, 255).astype(np.uint8)
        yy, xx = np.mgrid[0:self.h, 0:self.w].astype(np.float32)
        r2 = ((xx - self.w / 2) / (self.w / 2)) ** 2 + ((yy - self.h / 2) / (self.h / 2)) ** 2
        vig = 1.0 - rng.uniform(0.08, 0.25) * r2 / 2.0
        self.vignette = np.repeat((vig * 255).clip(0, 255).astype(np.uint8)[..., None], 3, axis=2)
        self.rng_frame = np.random.default_rng(rng.integers(2 ** 63))
        self.motion_blur = rng.random() < 0.7
        self._prev_tips: dict[int, np.ndarray] = {}

    # ------------------------------------------------------------ geometry
    def to_cam(self, f: int, pts_w: np.ndarray) -> np.ndarray:
        cam = self.sim.camera
        return (pts_w - cam.centre[f]) @ cam.rot_wc[f]

    def project(self, pc: np.ndarray) -> np.ndarray:
        z = np.maximum(pc[..., 2:3], 1e-6)
        uv = pc[..., :2] / z
        return np.stack([uv[..., 0] * self.K[0, 0] + self.K[0, 2], uv[..., 1] * self.K[1, 1] + self.K[1, 2]], axis=-1)

    def _plane_homography(self, f: int, origin, ax_u, ax_v, tex_w, tex_h, size_u, size_v) -> np.ndarray:
        """Homography texture pixel -> image pixel for a world plane origin + a*ax_u + b*ax_v."""
        cam = self.sim.camera
        Rcw = cam.rot_wc[f].T
        t = -Rcw @ cam.centre[f]
        A = np.array([[size_u / tex_w, 0, 0], [0, size_v / tex_h, 0], [0, 0, 1.0]])
        M = np.stack([Rcw @ ax_u, Rcw @ ax_v, Rcw @ origin + t], axis=1)
        return self.K @ M @ A

    def shade(self, albedo, normal_w: np.ndarray, shiny: float = 0.0, view_w: np.ndarray | None = None) -> tuple:
        L = self.light
        n = normal_w / max(np.linalg.norm(normal_w), 1e-9)
        lam = max(0.0, float(n @ L.direction))
        c = np.asarray(albedo, np.float64) * L.tint * self.exposure * (L.ambient + L.diffuse * lam)
        if shiny and view_w is not None:
            r = 2 * (n @ L.direction) * n - L.direction
            spec = max(0.0, float(r @ view_w)) ** 24
            c = c + 255 * shiny * spec
        return tuple(float(v) for v in np.clip(c, 0, 255))

    # ------------------------------------------------------------ frame
    def render(self, f: int, hands_only: bool = False) -> np.ndarray:
        """Frame f as (h, w, 3) uint8 RGB. hands_only: the hands on black (for checks)."""
        img = np.zeros((self.h, self.w, 3), np.uint8)
        if not hands_only:
            self._background(f, img)
        prims = []  # (depth, kind, payload)
        cam_w = self.sim.camera.centre[f]
        if not hands_only:
            prims += self._object_prims(f, cam_w)
        for h in self.sim.hands:
            if h.present:
                prims += self._hand_prims(f, h, cam_w)
        if not hands_only:
            self._shadows(f, img)
        prims.sort(key=lambda p: -p[0])
        for _, draw in prims:
            draw(img)
        if hands_only:
            return img
        self._effects(f, img)
        return img

    def _background(self, f: int, img: np.ndarray) -> None:
        far = self.table_far
        Hw = self._plane_homography(f, np.array([TABLE_X[0], far, 0.9]), np.array([1.0, 0, 0]), np.array([0, 0, -1.0]),
                                    self.wall.shape[1], self.wall.shape[0], TABLE_X[1] - TABLE_X[0], 0.9)
        cv2.warpPerspective(self.wall, Hw, (self.w, self.h), dst=img, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        Ht = self._plane_homography(f, np.array([TABLE_X[0], far, 0.0]), np.array([1.0, 0, 0]), np.array([0, -1.0, 0]),
                                    TEX_W, TEX_H, TABLE_X[1] - TABLE_X[0], far - TABLE_Y[0])
        cv2.warpPerspective(self.table, Ht, (self.w, self.h), dst=img, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_TRANSPARENT)
        # The table's front edge casts a thin dark line where it meets the wall.
        edge = self.project(self.to_cam(f, np.array([[TABLE_X[0], far, 0.0], [TABLE_X[1], far, 0.0]])))
        cv2.line(img, _pt(edge[0]), _pt(edge[1]), (40, 35, 30), max(1, int(round(2 * self.scale))), cv2.LINE_AA, SHIFT)

    # ------------------------------------------------------------ objects
    def _part_pose(self, f: int, part: Part) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        o = self.sim.obj
        s = o.scale[f]
        if part.movable:
            R, c = o.part_rot[f], o.part_pos[f]
        else:
            R, c = o.rot[f], o.pos[f] + o.rot[f] @ (part.centre * s)
        return R, c, s

    def _object_prims(self, f: int, cam_w: np.ndarray) -> list:
        prims = []
        for part in self.sim.obj.inst.parts:
            R, c, s = self._part_pose(f, part)
            depth = float(self.to_cam(f, c[None])[0, 2])
            if depth < 0.03:
                continue
            if part.kind == "cylinder":
                axis = R @ (part.axis if part.axis is not None else np.array([0, 0, 1.0]))
                r = part.dims[0] * s[0]
                hh = part.dims[1] * (s[2] if part.axis is None else s[0])
                prims.append((depth, _bind(self._draw_cylinder, f, part, c, axis, r, hh, R, cam_w)))
            elif part.kind == "box":
                prims.append((depth, _bind(self._draw_box, f, part, c, R, np.asarray(part.dims) * s, cam_w)))
            elif part.kind == "sphere":
                prims.append((depth, _bind(self._draw_sphere, f, part, c, part.dims[0] * s[0], cam_w)))
            elif part.kind == "handle":
                prims.append((depth + 0.002, _bind(self._draw_handle, f, part, c, R, cam_w)))
        return prims

    def _draw_cylinder(self, img, f, part: Part, c, axis, r, hh, R, cam_w):
        n = 22
        e1 = np.cross(axis, [0.0, 0.0, 1.0] if abs(axis[2]) < 0.9 else [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(axis, e1)
        th = np.linspace(0, 2 * np.pi, n, endpoint=False)
        ring = np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2  # (n, 3) normals
        bot = c - hh * axis + r * ring
        top = c + hh * axis + r * ring
        pc = self.to_cam(f, np.concatenate([bot, top]))
        if pc[:, 2].min() < 0.02:
            return
        uv = self.project(pc)
        ub, ut = uv[:n], uv[n:]
        dark = self.shade(part.colour, -self.light.direction)
        hull = cv2.convexHull(_fix(uv))
        cv2.fillConvexPoly(img, hull, dark, cv2.LINE_AA, SHIFT)
        view = cam_w - c
        view /= np.linalg.norm(view)
        bands = [(0.0, 1.0, part.colour)]
        if part.stripe is not None:
            z0, z1, col = part.stripe
            a, b = z0 / (2 * hh), z1 / (2 * hh)
            bands = [(0.0, a, part.colour), (a, b, col), (b, 1.0, part.colour)]
        for k in range(n):
            k2 = (k + 1) % n
            nrm = ring[k] + ring[k2]
            mid = c + r * nrm / 2
            if nrm @ (cam_w - mid) <= 0:
                continue
            for a, b, col in bands:
                pa0, pa1 = ub[k] + a * (ut[k] - ub[k]), ub[k2] + a * (ut[k2] - ub[k2])
                pb0, pb1 = ub[k] + b * (ut[k] - ub[k]), ub[k2] + b * (ut[k2] - ub[k2])
                quad = _fix(np.array([pa0, pa1, pb1, pb0]))
                cv2.fillConvexPoly(img, quad, self.shade(col, nrm, part.shiny, view), cv2.LINE_8, SHIFT)
        for sign, ring_uv in ((1.0, ut), (-1.0, ub)):
            capc = c + sign * hh * axis
            if (sign * axis) @ (cam_w - capc) > 0:
                col = self.shade(part.colour, sign * axis, part.shiny, view)
                cv2.fillConvexPoly(img, _fix(ring_uv), col, cv2.LINE_AA, SHIFT)
                if part.movable or part.kind == "cylinder" and r > 0.03:
                    inner = ring_uv * 0.8 + ring_uv.mean(0) * 0.2
                    cv2.polylines(img, [_fix(inner)], True, tuple(v * 0.85 for v in col), 1, cv2.LINE_AA, SHIFT)
        cv2.polylines(img, [hull], True, tuple(v * 0.6 for v in dark), 1, cv2.LINE_AA, SHIFT)

    def _draw_box(self, img, f, part: Part, c, R, half, cam_w):
        signs = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1], [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], float)
        corners = c + (signs * half) @ R.T
        pc = self.to_cam(f, corners)
        if pc[:, 2].min() < 0.02:
            return
        uv = self.project(pc)
        faces = [((0, 1, 2, 3), -2), ((4, 5, 6, 7), 2), ((0, 1, 5, 4), -1), ((3, 2, 6, 7), 1), ((0, 3, 7, 4), -0.5), ((1, 2, 6, 5), 0.5)]
        view = cam_w - c
        view /= np.linalg.norm(view)
        flat = half[2] < min(half[0], half[1])
        for idx, ax in faces:
            axis_i = {2: 2, 1: 1, 0.5: 0}[abs(ax)]
            nrm = R[:, axis_i] * np.sign(ax)
            fc = corners[list(idx)].mean(0)
            if nrm @ (cam_w - fc) <= 0:
                continue
            col = self.shade(part.colour, nrm, part.shiny, view)
            poly = uv[list(idx)]
            cv2.fillConvexPoly(img, _fix(poly), col, cv2.LINE_AA, SHIFT)
            if part.stripe is not None:
                s0, s1, scol = part.stripe
                if flat and axis_i == 2 and ax > 0:  # a print on the top face
                    q = _inset(poly, s0, s1, s0, s1)
                elif not flat and axis_i != 2:  # a band around the sides
                    q = _band(poly, s0, s1)
                else:
                    q = None
                if q is not None:
                    cv2.fillConvexPoly(img, _fix(q), self.shade(scol, nrm, part.shiny, view), cv2.LINE_AA, SHIFT)
            cv2.polylines(img, [_fix(poly)], True, tuple(v * 0.7 for v in col), 1, cv2.LINE_AA, SHIFT)

    def _draw_sphere(self, img, f, part: Part, c, r, cam_w):
        pc = self.to_cam(f, c[None])[0]
        if pc[2] < 0.03:
            return
        u = self.project(pc[None])[0]
        rad = self.K[0, 0] * r / pc[2]
        L = self.light.direction
        Lc = L @ self.sim.camera.rot_wc[f]  # light direction in camera axes
        off = np.array([Lc[0], Lc[1]])
        steps = 6
        for i in range(steps + 1):
            t = i / steps
            nrm_cam = np.array([off[0] * t, off[1] * t, -np.sqrt(max(0.0, 1 - t * t * (off @ off)))])
            nrm_w = self.sim.camera.rot_wc[f] @ nrm_cam
            col = self.shade(part.colour, nrm_w if i else -L * 0.2 + nrm_w, part.shiny * (i == steps), (cam_w - c) / np.linalg.norm(cam_w - c))
            cc = u + off * rad * 0.55 * t
            cv2.circle(img, _pt(cc), int(round(rad * (1 - 0.8 * t) * ONE)), col, -1, cv2.LINE_AA, SHIFT)

    def _draw_handle(self, img, f, part: Part, c, R, cam_w):
        arc, tube = part.dims
        th = np.linspace(-np.pi / 2, np.pi / 2, 12)
        pts = c + arc * (np.cos(th)[:, None] * R[:, 0] * 0.9 + np.sin(th)[:, None] * R[:, 2])
        pc = self.to_cam(f, pts)
        if pc[:, 2].min() < 0.03:
            return
        uv = self.project(pc)
        thick = max(1, int(round(2 * self.K[0, 0] * tube / pc[:, 2].mean())))
        col = self.shade(part.colour, R[:, 0], part.shiny, (cam_w - c) / np.linalg.norm(cam_w - c))
        cv2.polylines(img, [_fix(uv)], False, tuple(v * 0.6 for v in col), thick + 2, cv2.LINE_AA, SHIFT)
        cv2.polylines(img, [_fix(uv)], False, col, thick, cv2.LINE_AA, SHIFT)

    def _shadows(self, f: int, img: np.ndarray) -> None:
        """Soft shadows of the object and hands on the table along the light direction."""
        L = self.light.direction
        pts_sets = []
        o = self.sim.obj
        for part in o.inst.parts:
            R, c, s = self._part_pose(f, part)
            ext = max(part.dims[:2]) if part.kind != "sphere" else part.dims[0]
            pts_sets.append((c + np.array([[dx, dy, dz] for dx in (-ext, ext) for dy in (-ext, ext) for dz in (-part.dims[-1] if part.kind == "cylinder" else 0, 0)]), 0))
        hand_pts = []
        for h in self.sim.hands:
            if h.present:
                hand_pts.append(h.joints_w[f])
        mask = np.zeros((self.h, self.w), np.uint8)
        for pts, _ in pts_sets:
            if pts[:, 2].min() > 0.25:
                continue
            sh = pts - (pts[:, 2:3] / L[2]) * L
            sh[:, 2] = 0.0
            pc = self.to_cam(f, sh)
            if pc[:, 2].min() < 0.03:
                continue
            cv2.fillConvexPoly(mask, cv2.convexHull(_fix(self.project(pc))), 200, cv2.LINE_AA, SHIFT)
        for j in hand_pts:
            hgt = float(j[:, 2].mean())
            if hgt > 0.3:
                continue
            sh = j - (j[:, 2:3] / L[2]) * L
            sh[:, 2] = 0.0
            pc = self.to_cam(f, sh)
            if pc[:, 2].min() < 0.03:
                continue
            uv = self.project(pc)
            strength = int(200 * max(0.2, 1 - hgt / 0.3))
            thick = max(2, int(self.K[0, 0] * 0.016 / pc[:, 2].mean()))
            for f0 in range(5):
                chain = [0] + list(range(1 + 4 * f0, 5 + 4 * f0))
                cv2.polylines(mask, [_fix(uv[chain])], False, strength, thick, cv2.LINE_AA, SHIFT)
            cv2.fillConvexPoly(mask, cv2.convexHull(_fix(uv[[0, 1, 5, 9, 13, 17]])), strength, cv2.LINE_AA, SHIFT)
        ys, xs = np.nonzero(mask)
        if len(ys) == 0:
            return
        k = int(9 * self.scale) | 1
        pad = 2 * k
        y0, y1 = max(0, ys.min() - pad), min(self.h, ys.max() + pad + 1)
        x0, x1 = max(0, xs.min() - pad), min(self.w, xs.max() + pad + 1)
        m = cv2.GaussianBlur(mask[y0:y1, x0:x1], (k, k), 0).astype(np.float32) * (self.light.shadow / 255.0)
        roi = img[y0:y1, x0:x1].astype(np.float32)
        img[y0:y1, x0:x1] = (roi * (1.0 - m[..., None])).astype(np.uint8)

    # ------------------------------------------------------------ hands
    def _hand_prims(self, f: int, hand, cam_w: np.ndarray) -> list:
        j_w = hand.joints_w[f]
        R = hand.rot[f]
        pc = self.to_cam(f, j_w)
        if pc[:, 2].min() < 0.03:
            return []
        uv = self.project(pc)
        z = pc[:, 2]
        fx = self.K[0, 0]
        sgn = -1.0 if hand.left else 1.0
        skin = np.asarray(hand.skin, np.float64)
        dorsal_visible = float(R[:, 2] @ (cam_w - j_w[0])) < 0  # palm normal points away from the camera
        prims = []
        L = self.light.direction
        rad_joint = np.zeros(21)
        rad_joint[0] = 0.02
        for fi in range(5):
            for b in range(3):
                rad_joint[1 + 4 * fi + b + 1] = hand.radii[fi, b]
            rad_joint[1 + 4 * fi] = hand.radii[fi, 0] * 1.08
        rad_px = fx * rad_joint / z

        # Light factor per bone from the bone's side facing the light.
        def tone(normal) -> tuple:
            return self.shade(skin, normal)

        view_dir = (cam_w - j_w[0]) / np.linalg.norm(cam_w - j_w[0])
        base_tone = tone(0.7 * view_dir + 0.3 * L)
        Lc = (L @ self.sim.camera.rot_wc[f])[:2]
        # Palm and forearm.
        wrist = j_w[0]
        ws = hand.radii[1, 0] / 0.0092
        w_r = wrist + sgn * R[:, 0] * 0.026 * ws + R[:, 1] * 0.004
        w_u = wrist - sgn * R[:, 0] * 0.024 * ws + R[:, 1] * 0.004
        palm_w = np.stack([w_u, w_r, j_w[1], j_w[2], j_w[5], j_w[9], j_w[13], j_w[17]])
        palm_c = self.to_cam(f, palm_w)
        palm_uv = self.project(palm_c)
        palm_col = tuple(min(255.0, v * (1.06 if not dorsal_visible else 1.0)) for v in base_tone)
        prims.append((float(palm_c[:, 2].mean()) + 0.004, _bind(self._draw_palm, palm_uv, palm_col, uv, rad_px)))
        # The forearm runs from the wrist toward the shoulder (below and behind the camera),
        # bent a little toward the hand's own long axis.
        shoulder = np.array([sgn * 0.2, -0.42, 0.22])
        to_sh = shoulder - wrist
        to_sh /= np.linalg.norm(to_sh)
        fore_dir = 0.65 * to_sh - 0.35 * R[:, 1]
        fore_dir /= np.linalg.norm(fore_dir)
        elbow = wrist + fore_dir * 0.26
        cuff = wrist + fore_dir * 0.07
        prims.append((float(self.to_cam(f, ((wrist + elbow) / 2)[None])[0, 2]) + 0.01,
                      _bind(self._draw_forearm, f, wrist, cuff, elbow, base_tone, hand.sleeve, ws)))
        # Fingers: proximal and distal groups, each drawn in layers (outline, body, light).
        for fi in range(5):
            chain = [1 + 4 * fi + k for k in range(4)]
            groups = ([chain[0], chain[1]], chain[1:]) if fi > 0 else ([0, chain[0], chain[1]], chain[1:])
            for gi, g in enumerate(groups):
                depth = float(z[g].mean())
                bone_dir = j_w[g[-1]] - j_w[g[0]]
                side = np.cross(bone_dir, view_dir)
                side /= max(np.linalg.norm(side), 1e-9)
                nrm = view_dir * 0.7 + side * float(np.sign(side @ L)) * 0.5
                col = tone(nrm)
                light_px = np.array([Lc[0], Lc[1]])
                nail = dorsal_visible and gi == 1 and fi >= 0
                thumb_base = fi == 0 and gi == 0
                prims.append((depth, _bind(self._draw_finger, uv[g], rad_px[g] * (1.25 if thumb_base else 1.0), col, light_px, nail, g[-1] in (4, 8, 12, 16, 20))))
        return prims

    def _draw_palm(self, img, palm_uv, col, uv, rad_px):
        poly = _fix(palm_uv)
        outline = tuple(v * 0.6 for v in col)
        cv2.fillPoly(img, [poly], outline, cv2.LINE_AA, SHIFT)
        cv2.polylines(img, [poly], True, outline, max(2, int(rad_px[[5, 9, 13, 17]].mean() * 1.6)), cv2.LINE_AA, SHIFT)
        cv2.polylines(img, [poly], True, col, max(1, int(rad_px[[5, 9, 13, 17]].mean() * 1.3)), cv2.LINE_AA, SHIFT)
        cv2.fillPoly(img, [poly], col, cv2.LINE_AA, SHIFT)
        # Knuckle row, slightly darker.
        for j in (5, 9, 13, 17):
            cv2.circle(img, _pt(uv[j]), int(rad_px[j] * ONE), tuple(v * 0.96 for v in col), -1, cv2.LINE_AA, SHIFT)

    def _draw_forearm(self, img, f, wrist, cuff, elbow, col, sleeve, ws):
        pts = np.stack([wrist, cuff, elbow])
        pc = self.to_cam(f, pts)
        if pc[0, 2] < 0.03:
            return
        # Clip the arm where it passes behind the image plane.
        for i in (1, 2):
            if pc[i, 2] < 0.03:
                t = (pc[i - 1, 2] - 0.03) / max(pc[i - 1, 2] - pc[i, 2], 1e-9)
                pc[i] = pc[i - 1] + t * (pc[i] - pc[i - 1])
                pc[i + 1:] = pc[i]
                break
        uv = self.project(pc)
        fx = self.K[0, 0]
        r = np.array([0.022, 0.026, 0.031]) * ws
        rp = fx * r / pc[:, 2]
        sl = np.asarray(sleeve, np.float64) * self.exposure * (self.light.ambient + self.light.diffuse * 0.6) * self.light.tint
        sl = tuple(float(v) for v in sl.clip(0, 255))
        for (a, b, c_) in ((1, 2, sl), (0, 1, col)):
            thick = int(max(2, rp[a] + rp[b]))
            cv2.line(img, _pt(uv[a]), _pt(uv[b]), tuple(v * 0.6 for v in c_), thick + 2, cv2.LINE_AA, SHIFT)
            cv2.line(img, _pt(uv[a]), _pt(uv[b]), c_, thick, cv2.LINE_AA, SHIFT)
        cv2.circle(img, _pt(uv[1]), int(rp[1] * 1.05 * ONE), sl, -1, cv2.LINE_AA, SHIFT)

    def _draw_finger(self, img, pts, rads, col, light_px, nail, has_tip):
        outline = tuple(v * 0.58 for v in col)
        hi = tuple(min(255.0, v * 1.16 + 6) for v in col)
        n = len(pts)
        for layer, colr, grow in ((0, outline, 1.0 + 1.2 / max(rads.mean(), 1)), (1, col, 1.0), (2, hi, 0.38)):
            for i in range(n):
                r = rads[i] * grow
                c = pts[i] + (light_px * rads[i] * 0.4 if layer == 2 else 0)
                cv2.circle(img, _pt(c), max(1, int(r * ONE)), colr, -1, cv2.LINE_AA, SHIFT)
                if i + 1 < n:
                    r2 = rads[i + 1] * grow
                    c2 = pts[i + 1] + (light_px * rads[i + 1] * 0.4 if layer == 2 else 0)
                    cv2.line(img, _pt(c), _pt(c2), colr, max(1, int(round(r + r2))), cv2.LINE_AA, SHIFT)
        if nail and has_tip and n >= 2:
            d = pts[-1] - pts[-2]
            L = np.linalg.norm(d)
            if L > 2:
                ang = float(np.degrees(np.arctan2(d[1], d[0])))
                c = pts[-1] - d / L * rads[-1] * 0.4
                axes = (max(1, int(rads[-1] * 0.75 * ONE)), max(1, int(rads[-1] * 0.55 * ONE)))
                cv2.ellipse(img, _pt(c), axes, ang, 0, 360, tuple(min(255.0, v * 1.1 + 18) for v in col), -1, cv2.LINE_AA, SHIFT)

    # ------------------------------------------------------------ camera effects
    def _effects(self, f: int, img: np.ndarray) -> None:
        if self.motion_blur:
            for hi, h in enumerate(self.sim.hands):
                if not h.present:
                    continue
                tips = self.project(self.to_cam(f, h.joints_w[f][[0, 8, 12]]))
                prev = self._prev_tips.get(hi)
                self._prev_tips[hi] = tips
                if prev is None:
                    continue
                v = (tips - prev).mean(0)
                speed = float(np.linalg.norm(v))
                if speed < 2.5 * self.scale:
                    continue
                L = int(min(speed * 0.6, 12 * self.scale)) | 1
                k = np.zeros((L, L), np.float32)
                d = v / speed
                for t in np.linspace(-0.5, 0.5, L * 2):
                    k[int(round(L // 2 + t * (L - 1) * d[1])), int(round(L // 2 + t * (L - 1) * d[0]))] = 1
                k /= k.sum()
                allp = self.project(self.to_cam(f, h.joints_w[f]))
                pad = int(30 * self.scale)
                x0, y0 = np.floor(allp.min(0)).astype(int) - pad
                x1, y1 = np.ceil(allp.max(0)).astype(int) + pad
                x0, y0, x1, y1 = max(0, x0), max(0, y0), min(self.w, x1), min(self.h, y1)
                if x1 - x0 > L and y1 - y0 > L:
                    img[y0:y1, x0:x1] = cv2.filter2D(img[y0:y1, x0:x1], -1, k)
        if self.blur_sigma > 0.05:
            cv2.GaussianBlur(img, (0, 0), self.blur_sigma, dst=img)
        cv2.multiply(img, self.vignette, dst=img, scale=1.0 / 255.0)
        ox, oy = self.rng_frame.integers(0, 16, 2)
        cv2.add(img, self.noise_pos[oy:oy + self.h, ox:ox + self.w], dst=img)
        cv2.subtract(img, self.noise_neg[oy:oy + self.h, ox:ox + self.w], dst=img)


def _fix(uv: np.ndarray) -> np.ndarray:
    """Float pixel coordinates -> int32 points with SHIFT fractional bits."""
    return np.round(np.asarray(uv) * ONE).astype(np.int32).reshape(-1, 1, 2)


def _pt(p) -> tuple[int, int]:
    return int(round(p[0] * ONE)), int(round(p[1] * ONE))


def _bind(fn, *args):
    return lambda img: fn(img, *args)


def _inset(poly: np.ndarray, u0, u1, v0, v1) -> np.ndarray:
    """Sub-quad of a projected quad (corners in order) by bilinear fractions."""
    p0, p1, p2, p3 = poly

    def at(u, v):
        a = p0 + u * (p1 - p0)
        b = p3 + u * (p2 - p3)
        return a + v * (b - a)

    return np.array([at(u0, v0), at(u1, v0), at(u1, v1), at(u0, v1)])


def _band(poly: np.ndarray, z0, z1) -> np.ndarray:
    """A horizontal band on a side face whose corners are (bottom, bottom, top, top)."""
    p0, p1, p2, p3 = poly
    return np.array([p0 + z0 * (p3 - p0), p1 + z0 * (p2 - p1), p1 + z1 * (p2 - p1), p0 + z1 * (p3 - p0)])
