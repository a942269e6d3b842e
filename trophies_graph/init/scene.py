"""Scene points from depth sources: voxels seen by several cameras, one patch per view and voxel.

The valid, confident pixels of every depth source (metric depth maps or pointmaps), mapped to the
world with the initial cameras and per-view scales, are voxelised; a voxel seen by ≥ 2 cameras is
a scene point, and each (view, voxel) pair is one patch summarised by its confidence-weighted
camera-frame centroid and mean pixel (:class:`ScenePatches`: the patch's sufficient statistics
for the projection and log-depth factors). World z up, metres; pixels of the calibrated image.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from trophies_graph.camera import undistort_pixels


@dataclass
class ScenePatches:
    """Scene points and their per-view patches.

    - ``points`` (N,3) initial world positions (m);
    - per patch (P patches; a patch = the pixels of one view in one voxel, confidence-weighted):
      ``view`` (P,) index into ``views``, ``point`` (P,) scene point index, ``centroid`` (P,3)
      camera-frame centroid in the source's own units, ``pixel`` (P,2) mean original-image pixel;
    - ``views``: list of (depth source index in ``session.depth``, camera index, frame).
    """

    points: np.ndarray
    view: np.ndarray
    point: np.ndarray
    centroid: np.ndarray
    pixel: np.ndarray
    views: list


def view_points(src, n: int, intr):
    """Camera-frame points (M,3), pixels (M,2), conf (M,) of frame index n of a depth source."""
    vals = src.values[n]
    gh, gw = vals.shape[:2]
    cols, rows = np.meshgrid(np.arange(gw), np.arange(gh))
    grid = np.stack([cols, rows], -1).reshape(-1, 2).astype(np.float64)
    uv = grid @ src.to_image[:, :2].T + src.to_image[:, 2]
    conf = src.conf[n].reshape(-1)
    if src.kind == "depth":
        d = vals.reshape(-1)
        ok = np.isfinite(d) & (conf > 0)
        rays = undistort_pixels(intr, uv[ok]).rays
        q = rays / rays[:, 2:3] * d[ok, None]
    else:
        p = vals.reshape(-1, 3)
        ok = np.isfinite(p).all(1) & (conf > 0)
        q = p[ok]
    return q, uv[ok], conf[ok]


def scene_patches(session, w_T_c: np.ndarray, init_scale: dict, *, voxel: float = 0.3,
                  max_points: int = 250, conf_quantile: float = 0.2, min_cameras: int = 2) -> ScenePatches | None:
    """Scene points from the session's depth sources (see module docstring).

    ``w_T_c`` (T,C,4,4) initial cameras; ``init_scale``: depth source index → (N,) initial
    per-view scale to metres (source units × scale = metres). Pixels below the
    ``conf_quantile`` of their view's confidence are dropped; person pixels are invalid already.
    Returns None when no voxel is seen by ``min_cameras`` cameras (a warning says so)."""
    views, world, cams, pix, conf, q_all, view_of = [], [], [], [], [], [], []
    for s_idx, src in enumerate(session.depth):
        i = session.camera_index(src.camera)
        intr = session.cameras[i].intrinsics
        for n, t in enumerate(src.frames):
            q, uv, c = view_points(src, n, intr)
            if len(q) == 0:
                continue
            keep = c >= np.quantile(c, conf_quantile) if len(c) > 10 else np.ones(len(c), bool)
            q, uv, c = q[keep], uv[keep], c[keep]
            T = w_T_c[int(t), i]
            xw = (init_scale[s_idx][n] * q) @ T[:3, :3].T + T[:3, 3]
            v = len(views)
            views.append((s_idx, i, int(t)))
            world.append(xw)
            cams.append(np.full(len(q), i))
            pix.append(uv)
            conf.append(c)
            q_all.append(q)
            view_of.append(np.full(len(q), v))
    if not views:
        return None
    world, cams = np.concatenate(world), np.concatenate(cams)
    pix, conf, q_all, view_of = map(np.concatenate, (pix, conf, q_all, view_of))
    vox = np.floor(world / voxel).astype(np.int64)
    _, vid = np.unique(vox, axis=0, return_inverse=True)
    vid = vid.reshape(-1)
    n_vox = vid.max() + 1
    seen = np.zeros((n_vox, session.n_cameras), bool)
    seen[vid, cams] = True
    n_cams = seen.sum(1)
    members = np.bincount(vid, minlength=n_vox)
    good = np.where(n_cams >= min_cameras)[0]
    if len(good) == 0:
        warnings.warn("scene: no depth voxel is seen by two cameras; no scene points", stacklevel=2)
        return None
    order = good[np.lexsort((-members[good], -n_cams[good]))][:max_points]
    new_id = -np.ones(n_vox, np.int64)
    new_id[order] = np.arange(len(order))
    pid = new_id[vid]
    sel = pid >= 0
    points = np.zeros((len(order), 3))
    np.add.at(points, pid[sel], world[sel] * conf[sel, None])
    wsum = np.bincount(pid[sel], weights=conf[sel], minlength=len(order))
    points /= wsum[:, None]
    # patches: (view, point) groups
    key = view_of[sel] * len(order) + pid[sel]
    uk, inv = np.unique(key, return_inverse=True)
    W = np.bincount(inv, weights=conf[sel])
    cen = np.stack([np.bincount(inv, weights=conf[sel] * q_all[sel, a]) for a in range(3)], 1) / W[:, None]
    mp = np.stack([np.bincount(inv, weights=conf[sel] * pix[sel, a]) for a in range(2)], 1) / W[:, None]
    return ScenePatches(points, (uk // len(order)).astype(np.int64), (uk % len(order)).astype(np.int64),
                        cen, mp, views)


__all__ = ["ScenePatches", "scene_patches", "view_points"]
