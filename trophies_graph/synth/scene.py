"""Static scene geometry and camera rigs for synthetic sessions.

World z up, metres. The scene is a floor (``Floor``), four walls and a few boxes; it provides
ground-truth scene points and a ray caster for depth maps. Cameras: static rings looking at the
centre of the capture area, or head-mounted cameras rigidly attached to a wearer's head joint.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from trophies_graph.camera import Intrinsics
from trophies_graph.synth.motion import Floor


def look_at(center, target) -> np.ndarray:
    """``w_T_c`` (4×4) of an OpenCV camera at ``center`` looking at ``target`` (world z up)."""
    center, target = np.asarray(center, float), np.asarray(target, float)
    z = target - center
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = center
    return T


def ring_cameras(rng, n, radius=(4.0, 5.0), height=(1.5, 2.5), focal=1000.0, size=(1920, 1080),
                 distortion=False, target_height=0.9):
    """``n`` static cameras spread on a ring around the origin; returns (intrinsics, w_T_c (n,4,4))."""
    az0 = rng.uniform(0, 2 * np.pi)
    intr, poses = [], []
    for i in range(n):
        az = az0 + 2 * np.pi * i / n + rng.normal(0, 0.12)
        r, h = rng.uniform(*radius), rng.uniform(*height)
        c = np.array([r * np.cos(az), r * np.sin(az), h])
        target = np.array([rng.normal(0, 0.2), rng.normal(0, 0.2), target_height])
        poses.append(look_at(c, target))
        f = focal * rng.uniform(0.95, 1.05)
        w, hh = size
        dist = (rng.uniform(-0.08, 0.02), rng.uniform(-0.01, 0.02), 0.0, 0.0, 0.0) if distortion else (0.0,) * 5
        intr.append(Intrinsics(f, f, w / 2 + rng.normal(0, 5), hh / 2 + rng.normal(0, 5), w, hh, dist))
    return intr, np.stack(poses)


def head_T_camera(pitch_down=0.25) -> np.ndarray:
    """Head-mounted camera in the head joint's canonical frame (+y up, +z forward, +x left).

    The camera sits 9 cm forward and 6 cm above the head joint, looking forward, tilted down by
    ``pitch_down`` rad. OpenCV axes: x = −canonical x (right), y = −canonical y (down), z = forward.
    """
    T = np.eye(4)
    base = np.diag([-1.0, -1.0, 1.0])
    c, s = np.cos(pitch_down), np.sin(pitch_down)
    pitch = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])  # about camera x: z tilts toward +y (down)
    T[:3, :3] = base @ pitch
    T[:3, 3] = [0.0, 0.06, 0.09]
    return T


@dataclass
class Box:
    lo: np.ndarray
    hi: np.ndarray


@dataclass
class StaticScene:
    """Floor, walls at ``±half_extent`` (height ``wall_height``) and axis-aligned boxes."""

    floor: Floor = field(default_factory=Floor)
    half_extent: float = 6.0
    wall_height: float = 3.0
    boxes: list[Box] = field(default_factory=list)

    @classmethod
    def random(cls, rng, floor: Floor, n_boxes=3):
        boxes = []
        for i in range(n_boxes):
            az = rng.uniform(0, 2 * np.pi)
            r = rng.uniform(2.6, 3.4)
            size = rng.uniform(0.4, 0.9, 3)
            c = np.array([r * np.cos(az), r * np.sin(az)])
            z0 = floor.height(c)
            boxes.append(Box(np.array([*(c - size[:2] / 2), z0]), np.array([*(c + size[:2] / 2), z0 + size[2]])))
        return cls(floor, 6.0, 3.0, boxes)

    def sample_points(self, rng, n_floor=400, n_wall=200, n_box=60) -> np.ndarray:
        """Ground-truth static scene points (N, 3): floor texture, walls, box surfaces."""
        e = self.half_extent
        xy = rng.uniform(-e + 0.2, e - 0.2, (n_floor, 2))
        pts = [np.column_stack([xy, self.floor.height(xy)])]
        side = rng.integers(0, 4, n_wall)
        u = rng.uniform(-e, e, n_wall)
        z = rng.uniform(0.1, self.wall_height, n_wall)
        wx = np.where(side == 0, e, np.where(side == 1, -e, u))
        wy = np.where(side == 2, e, np.where(side == 3, -e, u))
        pts.append(np.column_stack([wx, wy, z + self.floor.height(np.column_stack([wx, wy]))]))
        for b in self.boxes:
            p = rng.uniform(b.lo, b.hi, (n_box, 3))
            face = rng.integers(0, 5, n_box)  # 4 sides and the top
            for k in range(n_box):
                f = face[k]
                if f == 4:
                    p[k, 2] = b.hi[2]
                else:
                    p[k, f // 2] = (b.lo if f % 2 == 0 else b.hi)[f // 2]
            pts.append(p)
        return np.vstack(pts)

    def raycast(self, origin, dirs) -> np.ndarray:
        """Distance along unit ``dirs`` (N, 3) from ``origin`` to the first surface; inf if none."""
        o = np.asarray(origin, float)
        d = np.asarray(dirs, float)
        best = np.full(len(d), np.inf)
        n = self.floor.normal
        denom = d @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -(o @ n) / denom
        hit = (t > 1e-6) & np.isfinite(t)
        p = o + t[:, None] * d
        hit &= (np.abs(p[:, 0]) <= self.half_extent) & (np.abs(p[:, 1]) <= self.half_extent)
        best = np.where(hit & (t < best), t, best)
        e = self.half_extent
        for axis in (0, 1):
            for sgn in (-1.0, 1.0):
                with np.errstate(divide="ignore", invalid="ignore"):
                    t = (sgn * e - o[axis]) / d[:, axis]
                p = o + t[:, None] * d
                zf = self.floor.height(p[:, :2])
                ok = (t > 1e-6) & (np.abs(p[:, 1 - axis]) <= e) & (p[:, 2] >= zf) & (p[:, 2] <= zf + self.wall_height)
                best = np.where(ok & (t < best), t, best)
        for b in self.boxes:
            with np.errstate(divide="ignore", invalid="ignore"):
                t1 = (b.lo - o) / d
                t2 = (b.hi - o) / d
            tmin = np.nanmax(np.minimum(t1, t2), axis=1)
            tmax = np.nanmin(np.maximum(t1, t2), axis=1)
            ok = (tmax >= tmin) & (tmin > 1e-6)
            best = np.where(ok & (tmin < best), tmin, best)
        return best
