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
TABLE_X = (-1.1, 1.1)
TABLE_Y = (-0.24, 0.75)
TEX_W, TEX_H = 1536, 704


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


FINGER_GROUPS = tuple(
    (g, fi, gi) for fi in range(5)
    for gi, g in enumerate(((0, 1, 2) if fi == 0 else (1 + 4 * fi, 2 + 4 * fi), tuple(range(2 + 4 * fi, 5 + 4 * fi)))))
TIPS = (4, 8, 12, 16, 20)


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
        self.exposure = rng.uniform(0.82, 1.12)
        L = self.light
        self._Ld = tuple(float(v) for v in L.direction)
        self._amb = tuple(float(v) for v in L.tint * self.exposure * L.ambient)
        self._dif = tuple(float(v) for v in L.tint * self.exposure * L.diffuse)
        gain = (L.tint * self.exposure * (L.ambient + L.diffuse * 0.8)).astype(np.float32)
        self.table = (table_texture(texture_rng).astype(np.float32) * gain).clip(0, 255).astype(np.uint8)
        wall = wall_texture(texture_rng).astype(np.float32) * gain * 0.9
        self.table_far = float(texture_rng.uniform(0.42, 0.7))
        self.blur_sigma = float(rng.choice([0.0, 0.0, rng.uniform(0.4, 1.1)])) * self.scale
        self.noise_std = float(rng.uniform(1.0, 4.0))
        # The background is drawn at half resolution, at most 640 px wide (it is out of focus
        # anyway), and upscaled.
        self.bw = max(16, min(self.w // 2, 640))
        self.bh = max(16, int(round(self.h * self.bw / self.w)))
        self.bK = self.K.copy()
        self.bK[0] *= self.bw / self.w
        self.bK[1] *= self.bh / self.h
        # A wall behind the table: a vertical gradient of the wall texture's mean colour.
        col = wall.reshape(-1, 3).mean(0)
        grad = np.linspace(1.05, 0.85, self.bh, dtype=np.float32)[:, None, None] * col[None, None]
        yy, xx = np.mgrid[0:self.bh, 0:self.bw].astype(np.float32)
        r2 = ((xx - self.bw / 2) / (self.bw / 2)) ** 2 + ((yy - self.bh / 2) / (self.bh / 2)) ** 2
        self.vignette_k = float(rng.uniform(0.08, 0.25))
        vig = (1.0 - self.vignette_k * r2 / 2.0).astype(np.float32)
        self.wall_img = (grad * vig[..., None]).clip(0, 255).astype(np.uint8)
        self.vignette_small = np.repeat((vig * 255).clip(0, 255).astype(np.uint8)[..., None], 3, axis=2)
        noise = rng.normal(0, self.noise_std, (self.h + 16, self.w + 16, 3))
        self.noise_pos = noise.clip(0, 255).astype(np.uint8)
        self.noise_neg = (-noise).clip(0, 255).astype(np.uint8)
        self.rng_frame = np.random.default_rng(rng.integers(2 ** 63))
        self.motion_blur = rng.random() < 0.7
        self._prev_tips: dict[int, np.ndarray] = {}
        self._small = np.zeros((self.bh, self.bw, 3), np.uint8)

    # ------------------------------------------------------------ geometry
    def to_cam(self, f: int, pts_w: np.ndarray) -> np.ndarray:
        cam = self.sim.camera
        return (pts_w - cam.centre[f]) @ cam.rot_wc[f]

    def project(self, pc: np.ndarray, K: np.ndarray | None = None) -> np.ndarray:
        K = self.K if K is None else K
        z = np.maximum(pc[..., 2:3], 1e-6)
        uv = pc[..., :2] / z
        return uv * (K[0, 0], K[1, 1]) + (K[0, 2], K[1, 2])

    def _plane_homography(self, f: int, K, origin, ax_u, ax_v, tex_w, tex_h, size_u, size_v) -> np.ndarray:
        """Homography texture pixel -> image pixel for a world plane origin + a*ax_u + b*ax_v."""
        cam = self.sim.camera
        Rcw = cam.rot_wc[f].T
        t = -Rcw @ cam.centre[f]
        A = np.array([[size_u / tex_w, 0, 0], [0, size_v / tex_h, 0], [0, 0, 1.0]])
        M = np.stack([Rcw @ ax_u, Rcw @ ax_v, Rcw @ origin + t], axis=1)
        return K @ M @ A

    def shade(self, albedo, n, shiny: float = 0.0, view=None) -> tuple:
        """Lambert (+ a Phong highlight) colour of albedo (RGB) with world normal n."""
        nx, ny, nz = float(n[0]), float(n[1]), float(n[2])
        nn = (nx * nx + ny * ny + nz * nz) ** 0.5 or 1.0
        lx, ly, lz = self._Ld
        d = (nx * lx + ny * ly + nz * lz) / nn
        lam = d if d > 0 else 0.0
        a, k = self._amb, self._dif
        spec = 0.0
        if shiny and view is not None:
            rx, ry, rz = 2 * d * nx / nn - lx, 2 * d * ny / nn - ly, 2 * d * nz / nn - lz
            sv = rx * view[0] + ry * view[1] + rz * view[2]
            spec = 255.0 * shiny * sv ** 24 if sv > 0 else 0.0
        return tuple(min(255.0, albedo[c] * (a[c] + k[c] * lam) + spec) for c in range(3))

    # ------------------------------------------------------------ frame
    def render(self, f: int, hands_only: bool = False) -> np.ndarray:
        """Frame f as (h, w, 3) uint8 RGB. hands_only: the hands on black (for checks)."""
        if hands_only:
            img = np.zeros((self.h, self.w, 3), np.uint8)
        else:
            img = self._background(f)
        prims = []  # (depth, draw)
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

    def _background(self, f: int) -> np.ndarray:
        small = self._small
        small[:] = self.wall_img
        far = self.table_far
        Ht = self._plane_homography(f, self.bK, np.array([TABLE_X[0], far, 0.0]), np.array([1.0, 0, 0]), np.array([0, -1.0, 0]),
                                    TEX_W, TEX_H, TABLE_X[1] - TABLE_X[0], far - TABLE_Y[0])
        cv2.warpPerspective(self.table, Ht, (self.bw, self.bh), dst=small, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_TRANSPARENT)
        edge = self.project(self.to_cam(f, np.array([[TABLE_X[0], far, 0.0], [TABLE_X[1], far, 0.0]])), self.bK)
        cv2.line(small, _pt(edge[0]), _pt(edge[1]), (40, 35, 30), 1, cv2.LINE_AA, SHIFT)
        cv2.multiply(small, self.vignette_small, dst=small, scale=1.0 / 255.0)
        return cv2.resize(small, (self.w, self.h), interpolation=cv2.INTER_LINEAR)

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
                prims.append((depth, _bind(self._draw_cylinder, f, part, c, axis, r, hh, cam_w)))
            elif part.kind == "box":
                prims.append((depth, _bind(self._draw_box, f, part, c, R, np.asarray(part.dims) * s, cam_w)))
            elif part.kind == "sphere":
                prims.append((depth, _bind(self._draw_sphere, f, part, c, part.dims[0] * s[0], cam_w)))
            elif part.kind == "handle":
                prims.append((depth + 0.002, _bind(self._draw_handle, f, part, c, R, cam_w)))
        return prims

    def _draw_cylinder(self, img, f, part: Part, c, axis, r, hh, cam_w):
        n = 16
        e1 = _cross(axis, (0.0, 0.0, 1.0) if abs(axis[2]) < 0.9 else (1.0, 0.0, 0.0))
        e1 /= np.linalg.norm(e1)
        e2 = _cross(axis, e1)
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
        view = view / np.linalg.norm(view)
        bands = [(0.0, 1.0, part.colour)]
        if part.stripe is not None:
            z0, z1, col = part.stripe
            a, b = z0 / (2 * hh), z1 / (2 * hh)
            bands = [(0.0, a, part.colour), (a, b, col), (b, 1.0, part.colour)]
        mids = ring + np.roll(ring, -1, axis=0)
        facing = ((cam_w - (c + r * mids / 2)) * mids).sum(1) > 0
        fixed = [(_fix(ub + a * (ut - ub)).reshape(-1, 2), _fix(ub + b * (ut - ub)).reshape(-1, 2), col) for a, b, col in bands]
        for k in np.nonzero(facing)[0]:
            k2 = (k + 1) % n
            for pa, pb, col in fixed:
                quad = np.array([pa[k], pa[k2], pb[k2], pb[k]], np.int32)
                cv2.fillConvexPoly(img, quad, self.shade(col, mids[k], part.shiny, view), cv2.LINE_8, SHIFT)
        for sign, ring_uv in ((1.0, ut), (-1.0, ub)):
            capc = c + sign * hh * axis
            if (sign * axis) @ (cam_w - capc) > 0:
                col = self.shade(part.colour, sign * axis, part.shiny, view)
                cv2.fillConvexPoly(img, _fix(ring_uv), col, cv2.LINE_AA, SHIFT)
                if part.movable or r > 0.03:
                    inner = ring_uv * 0.8 + ring_uv.mean(0) * 0.2
                    cv2.polylines(img, [_fix(inner)], True, tuple(v * 0.85 for v in col), 1, cv2.LINE_AA, SHIFT)
        cv2.polylines(img, [hull], True, tuple(v * 0.6 for v in dark), 1, cv2.LINE_AA, SHIFT)

    def _draw_box(self, img, f, part: Part, c, R, half, cam_w):
        corners = c + (BOX_SIGNS * half) @ R.T
        pc = self.to_cam(f, corners)
        if pc[:, 2].min() < 0.02:
            return
        uv = self.project(pc)
        view = cam_w - c
        view = view / np.linalg.norm(view)
        flat = half[2] < min(half[0], half[1])
        for idx, axis_i, sign in BOX_FACES:
            nrm = R[:, axis_i] * sign
            fc = corners[list(idx)].mean(0)
            if nrm @ (cam_w - fc) <= 0:
                continue
            col = self.shade(part.colour, nrm, part.shiny, view)
            poly = uv[list(idx)]
            cv2.fillConvexPoly(img, _fix(poly), col, cv2.LINE_AA, SHIFT)
            if part.stripe is not None:
                s0, s1, scol = part.stripe
                if flat and axis_i == 2 and sign > 0:  # a print on the top face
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
        Rwc = self.sim.camera.rot_wc[f]
        off = (L @ Rwc)[:2]  # light direction in camera axes
        view = (cam_w - c) / np.linalg.norm(cam_w - c)
        steps = 6
        for i in range(steps + 1):
            t = i / steps
            nrm_cam = np.array([off[0] * t, off[1] * t, -np.sqrt(max(0.0, 1 - t * t * (off @ off)))])
            nrm_w = Rwc @ nrm_cam
            col = self.shade(part.colour, nrm_w if i else -L * 0.2 + nrm_w, part.shiny * (i == steps), view)
            cv2.circle(img, _pt(u + off * rad * 0.55 * t), int(round(rad * (1 - 0.8 * t) * ONE)), col, -1, cv2.LINE_AA, SHIFT)

    def _draw_handle(self, img, f, part: Part, c, R, cam_w):
        arc, tube = part.dims
        th = np.linspace(-np.pi / 2, np.pi / 2, 10)
        pts = c + arc * (np.cos(th)[:, None] * R[:, 0] * 0.9 + np.sin(th)[:, None] * R[:, 2])
        pc = self.to_cam(f, pts)
        if pc[:, 2].min() < 0.03:
            return
        uv = _fix(self.project(pc))
        thick = max(1, int(round(2 * self.K[0, 0] * tube / pc[:, 2].mean())))
        col = self.shade(part.colour, R[:, 0], part.shiny, (cam_w - c) / np.linalg.norm(cam_w - c))
        cv2.polylines(img, [uv], False, tuple(v * 0.6 for v in col), thick + 2, cv2.LINE_AA, SHIFT)
        cv2.polylines(img, [uv], False, col, thick, cv2.LINE_AA, SHIFT)

    def _shadows(self, f: int, img: np.ndarray) -> None:
        """Soft shadows of the object and hands on the table along the light direction."""
        L = self.light.direction
        polys, lines = [], []
        for part in self.sim.obj.inst.parts:
            R, c, s = self._part_pose(f, part)
            ext = max(part.dims[:2]) if part.kind != "sphere" else part.dims[0]
            pts = c + SHADOW_BOX * np.array([ext, ext, part.dims[-1] if part.kind == "cylinder" else 0.0])
            if pts[:, 2].min() > 0.25:
                continue
            polys.append((pts, 200))
        for h in self.sim.hands:
            if not h.present:
                continue
            j = h.joints_w[f]
            hgt = float(j[:, 2].mean())
            if hgt < 0.3:
                lines.append((j, int(200 * max(0.2, 1 - hgt / 0.3))))
        if not polys and not lines:
            return
        shapes = []
        for pts, strength in polys + lines:
            sh = pts - (pts[:, 2:3] / L[2]) * L
            sh[:, 2] = 0.0
            pc = self.to_cam(f, sh)
            if pc[:, 2].min() < 0.03:
                continue
            shapes.append((self.project(pc), strength, pts is not None and len(pts) == 21, float(pc[:, 2].mean())))
        if not shapes:
            return
        allp = np.concatenate([s[0] for s in shapes])
        k = int(9 * self.scale) | 1
        pad = 2 * k + int(6 * self.scale)
        x0, y0 = np.floor(allp.min(0)).astype(int) - pad
        x1, y1 = np.ceil(allp.max(0)).astype(int) + pad
        x0, y0, x1, y1 = max(0, x0), max(0, y0), min(self.w, x1), min(self.h, y1)
        if x1 - x0 < 2 or y1 - y0 < 2:
            return
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        off = np.array([x0, y0])
        for uv, strength, is_hand, depth in shapes:
            uv = uv - off
            if is_hand:
                thick = max(2, int(self.K[0, 0] * 0.016 / depth))
                fx = _fix(uv).reshape(-1, 2)
                for f0 in range(5):
                    chain = [0] + list(range(1 + 4 * f0, 5 + 4 * f0))
                    cv2.polylines(mask, [fx[chain]], False, strength, thick, cv2.LINE_AA, SHIFT)
                cv2.fillConvexPoly(mask, cv2.convexHull(fx[[0, 1, 5, 9, 13, 17]]), strength, cv2.LINE_AA, SHIFT)
            else:
                cv2.fillConvexPoly(mask, cv2.convexHull(_fix(uv)), strength, cv2.LINE_AA, SHIFT)
        m = cv2.GaussianBlur(mask, (k, k), 0)
        gain = 255 - (m.astype(np.uint16) * int(self.light.shadow * 255) // 255).astype(np.uint8)
        roi = img[y0:y1, x0:x1]
        cv2.multiply(roi, cv2.merge([gain, gain, gain]), dst=roi, scale=1.0 / 255.0)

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
        skin = hand.skin
        view_dir = cam_w - j_w[0]
        view_dir = view_dir / np.linalg.norm(view_dir)
        dorsal_visible = float(R[:, 2] @ view_dir) < 0  # the palm normal points away from the camera
        L = self.light.direction
        rad_joint = joint_radii(hand.radii)
        rad_px = fx * rad_joint / z
        fixed = _fix(uv).reshape(-1, 2)
        base_tone = self.shade(skin, 0.7 * view_dir + 0.3 * L)
        Lc = (L @ self.sim.camera.rot_wc[f])[:2]
        light_px = Lc * ONE
        prims = []
        # Palm and forearm.
        wrist = j_w[0]
        ws = hand.radii[1, 0] / 0.0092
        w_r = wrist + sgn * R[:, 0] * 0.026 * ws + R[:, 1] * 0.004
        w_u = wrist - sgn * R[:, 0] * 0.024 * ws + R[:, 1] * 0.004
        palm_w = np.stack([w_u, w_r, j_w[1], j_w[2], j_w[5], j_w[9], j_w[13], j_w[17]])
        palm_c = self.to_cam(f, palm_w)
        palm_col = tuple(min(255.0, v * (1.06 if not dorsal_visible else 1.0)) for v in base_tone)
        knuckle_r = float(rad_px[[5, 9, 13, 17]].mean())
        prims.append((float(palm_c[:, 2].mean()) + 0.004, _bind(self._draw_palm, _fix(self.project(palm_c)), palm_col, fixed, rad_px, knuckle_r, light_px)))
        elbow_at = np.array([wrist[0] + sgn * 0.07, min(wrist[1] - 0.16, -0.3), max(0.04, wrist[2] - 0.14)])
        to_el = elbow_at - wrist
        to_el /= np.linalg.norm(to_el)
        fore_dir = 0.75 * to_el - 0.25 * R[:, 1]
        fore_dir /= np.linalg.norm(fore_dir)
        elbow = wrist + fore_dir * 0.26
        cuff = wrist + fore_dir * 0.07
        # The hand is painted over the forearm where they meet: the arm's depth key never
        # comes nearer than the palm's.
        palm_depth = float(palm_c[:, 2].mean())
        arm_depth = max(float(self.to_cam(f, ((wrist + elbow) / 2)[None])[0, 2]), palm_depth + 0.006)
        prims.append((arm_depth, _bind(self._draw_forearm, f, wrist + fore_dir * 0.012, cuff, elbow, base_tone, hand.sleeve, ws)))
        # Fingers: a proximal and a distal group each, drawn in layers (outline, body, light).
        for g, fi, gi in FINGER_GROUPS:
            gl = list(g)
            bone_dir = j_w[gl[-1]] - j_w[gl[0]]
            side = _cross(bone_dir, view_dir)
            side = side / (np.linalg.norm(side) + 1e-9)
            col = self.shade(skin, view_dir * 0.7 + side * (0.5 if side @ L > 0 else -0.5))
            rads = rad_px[gl] * (1.25 if fi == 0 and gi == 0 else 1.0)
            nail = dorsal_visible and gi == 1
            prims.append((float(z[gl].mean()), _bind(self._draw_finger, fixed[gl], rads, col, light_px, nail)))
        return prims

    def _draw_palm(self, img, poly, col, fixed, rad_px, knuckle_r, light_px):
        outline = tuple(v * 0.6 for v in col)
        cv2.polylines(img, [poly], True, outline, max(2, int(knuckle_r * 1.6)), cv2.LINE_AA, SHIFT)
        cv2.polylines(img, [poly], True, col, max(1, int(knuckle_r * 1.3)), cv2.LINE_AA, SHIFT)
        cv2.fillPoly(img, [poly], col, cv2.LINE_AA, SHIFT)
        # A soft highlight toward the light: two shrunken, shifted copies of the outline.
        pts = poly.reshape(-1, 2).astype(np.float64)
        c = pts.mean(0)
        size = float(np.abs(pts - c).max())
        for k, gain in ((0.7, 1.06), (0.45, 1.12)):
            q = c + (pts - c) * k + light_px / ONE * size * (1 - k) * 0.6
            cv2.fillPoly(img, [np.round(q).astype(np.int32).reshape(-1, 1, 2)], tuple(min(255.0, v * gain) for v in col), cv2.LINE_AA, SHIFT)
        dim = tuple(v * 0.94 for v in col)
        for j in (5, 9, 13, 17):
            cv2.circle(img, (int(fixed[j, 0]), int(fixed[j, 1])), int(rad_px[j] * 0.9 * ONE), dim, -1, cv2.LINE_AA, SHIFT)

    def _draw_forearm(self, img, f, wrist, cuff, elbow, col, sleeve, ws):
        pc = self.to_cam(f, np.stack([wrist, cuff, elbow]))
        if pc[0, 2] < 0.03:
            return
        # Clip the arm where it passes behind the image plane.
        for i in (1, 2):
            if pc[i, 2] < 0.03:
                t = (pc[i - 1, 2] - 0.03) / max(pc[i - 1, 2] - pc[i, 2], 1e-9)
                pc[i] = pc[i - 1] + t * (pc[i] - pc[i - 1])
                pc[i + 1:] = pc[i]
                break
        uv = _fix(self.project(pc)).reshape(-1, 2)
        rp = self.K[0, 0] * np.array([0.019, 0.022, 0.026]) * ws / pc[:, 2]
        sl = tuple(min(255.0, sleeve[c] * (self._amb[c] + self._dif[c] * 0.6)) for c in range(3))
        Lc = (self.light.direction @ self.sim.camera.rot_wc[f])[:2] * ONE
        for a, b, c_ in ((1, 2, sl), (0, 1, col)):
            thick = int(max(2, rp[a] + rp[b]))
            pa, pb = (int(uv[a, 0]), int(uv[a, 1])), (int(uv[b, 0]), int(uv[b, 1]))
            cv2.line(img, pa, pb, tuple(v * 0.6 for v in c_), thick + 2, cv2.LINE_AA, SHIFT)
            cv2.line(img, pa, pb, c_, thick, cv2.LINE_AA, SHIFT)
            o = Lc * (thick * 0.22)
            cv2.line(img, (int(pa[0] + o[0]), int(pa[1] + o[1])), (int(pb[0] + o[0]), int(pb[1] + o[1])),
                     tuple(min(255.0, v * 1.1) for v in c_), max(1, thick // 3), cv2.LINE_AA, SHIFT)

    def _draw_finger(self, img, pts, rads, col, light_px, nail):
        """pts (n, 2) fixed-point joint positions, rads (n,) pixel radii; thick lines have round caps."""
        outline = tuple(v * 0.58 for v in col)
        hi = tuple(min(255.0, v * 1.16 + 6) for v in col)
        n = len(pts)
        seg_r = [(rads[i] + rads[i + 1]) * 0.5 for i in range(n - 1)]
        P = [(int(p[0]), int(p[1])) for p in pts]
        grow = 1.0 + 1.2 / max(float(rads.mean()), 1.0)
        for i in range(n - 1):
            cv2.line(img, P[i], P[i + 1], outline, max(1, int(round(2 * seg_r[i] * grow))), cv2.LINE_AA, SHIFT)
        for i in range(n - 1):
            cv2.line(img, P[i], P[i + 1], col, max(1, int(round(2 * seg_r[i]))), cv2.LINE_AA, SHIFT)
        for i in range(n - 1):
            o = light_px * (seg_r[i] * 0.4)
            a = (int(P[i][0] + o[0]), int(P[i][1] + o[1]))
            b = (int(P[i + 1][0] + o[0]), int(P[i + 1][1] + o[1]))
            cv2.line(img, a, b, hi, max(1, int(round(0.75 * seg_r[i]))), cv2.LINE_AA, SHIFT)
        if nail and n >= 2:
            d = (pts[-1] - pts[-2]) / ONE
            L = float(np.hypot(d[0], d[1]))
            if L > 2:
                ang = float(np.degrees(np.arctan2(d[1], d[0])))
                c = pts[-1] / ONE - d / L * rads[-1] * 0.4
                axes = (max(1, int(rads[-1] * 0.75 * ONE)), max(1, int(rads[-1] * 0.55 * ONE)))
                cv2.ellipse(img, _pt(c), axes, ang, 0, 360, tuple(min(255.0, v * 1.1 + 18) for v in col), -1, cv2.LINE_AA, SHIFT)

    # ------------------------------------------------------------ camera effects
    def _effects(self, f: int, img: np.ndarray) -> None:
        if self.motion_blur:
            for hi, h in enumerate(self.sim.hands):
                if not h.present:
                    continue
                allp = self.project(self.to_cam(f, h.joints_w[f]))
                tips = allp[[0, 8, 12]]
                prev = self._prev_tips.get(hi)
                self._prev_tips[hi] = tips
                if prev is None:
                    continue
                v = (tips - prev).mean(0)
                speed = float(np.linalg.norm(v))
                if speed < 2.5 * self.scale:
                    continue
                L = int(min(speed * 0.4, 8 * self.scale)) | 1
                if L < 3:
                    continue
                k = np.zeros((L, L), np.float32)
                d = v / speed
                for t in np.linspace(-0.5, 0.5, L * 2):
                    k[int(round(L // 2 + t * (L - 1) * d[1])), int(round(L // 2 + t * (L - 1) * d[0]))] = 1
                k /= k.sum()
                pad = int(30 * self.scale)
                x0, y0 = np.floor(allp.min(0)).astype(int) - pad
                x1, y1 = np.ceil(allp.max(0)).astype(int) + pad
                x0, y0, x1, y1 = max(0, x0), max(0, y0), min(self.w, x1), min(self.h, y1)
                if x1 - x0 > L and y1 - y0 > L:
                    img[y0:y1, x0:x1] = cv2.filter2D(img[y0:y1, x0:x1], -1, k)
        defocus(img, self.blur_sigma)
        ox, oy = self.rng_frame.integers(0, 16, 2)
        cv2.add(img, self.noise_pos[oy:oy + self.h, ox:ox + self.w], dst=img)
        cv2.subtract(img, self.noise_neg[oy:oy + self.h, ox:ox + self.w], dst=img)


def stack_blur_radius(sigma: float) -> int:
    """The stack-blur radius whose kernel has standard deviation nearest sigma (pixels).

    OpenCV's stack blur of size 2r + 1 is a triangle of weights r + 1 - |i|, whose standard
    deviation is sqrt(r (r + 2) / 6) (about r / 2.45, not r / 1.25)."""
    r = max(1, int(np.floor(np.sqrt(1.0 + 6.0 * sigma * sigma) - 1.0)))
    return min((r, r + 1), key=lambda q: abs(np.sqrt(q * (q + 2) / 6.0) - sigma))


def defocus(img: np.ndarray, sigma: float) -> None:
    """Blur img in place by a defocus of standard deviation sigma pixels: a Gaussian for small
    sigma, a stack blur of the same standard deviation for large ones (its cost does not grow
    with the radius, which matters at 1080p)."""
    if sigma > 1.5:
        k = 2 * stack_blur_radius(sigma) + 1
        img[:] = cv2.stackBlur(img, (k, k))
    elif sigma > 0.05:
        cv2.GaussianBlur(img, (0, 0), sigma, dst=img)


BOX_SIGNS = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1], [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], float)
# (corner indices, axis, sign); side faces list their corners bottom, bottom, top, top.
BOX_FACES = (((0, 1, 2, 3), 2, -1.0), ((4, 5, 6, 7), 2, 1.0), ((0, 1, 5, 4), 1, -1.0), ((3, 2, 6, 7), 1, 1.0),
             ((0, 3, 7, 4), 0, -1.0), ((1, 2, 6, 5), 0, 1.0))
SHADOW_BOX = np.array([[dx, dy, dz] for dx in (-1, 1) for dy in (-1, 1) for dz in (-1, 0)], float)


def joint_radii(radii: np.ndarray) -> np.ndarray:
    """(21,) capsule radius at each joint from the (5, 3) bone radii."""
    r = np.zeros(21)
    r[0] = 0.02
    for fi in range(5):
        r[1 + 4 * fi] = radii[fi, 0] * 1.08
        r[2 + 4 * fi:5 + 4 * fi] = radii[fi]
    return r


def _cross(a, b) -> np.ndarray:
    """The cross product of two 3-vectors: the same arithmetic as np.cross (so the same
    bytes), without its axis handling, which cost about a tenth of the renderer's time."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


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
