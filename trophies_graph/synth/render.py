"""Render front-end-like measurements from ground truth: keypoints, depth, masks, initialisations.

Every function takes an explicit ``numpy.random.Generator`` so a scene is fully determined by its
seed. Shapes: C cameras, T frames, H people, K keypoints.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from trophies_graph.camera import Intrinsics, project, undistort_pixels


def world_to_camera(w_T_c, points) -> np.ndarray:
    """Points (N, 3) world → camera frame of ``w_T_c`` (4×4)."""
    R, t = w_T_c[:3, :3], w_T_c[:3, 3]
    return (points - t) @ R


def project_visible(intr: Intrinsics, w_T_c, points, min_depth=0.1):
    """Pixels (N, 2) of world points and a mask of those in front of the camera and in the image."""
    front = world_to_camera(w_T_c, points)[:, 2] > min_depth
    uv = np.where(front[:, None], project(intr, w_T_c, points).uv, np.nan)
    inside = front & (uv[:, 0] >= 0) & (uv[:, 0] < intr.width) & (uv[:, 1] >= 0) & (uv[:, 1] < intr.height)
    return uv, inside


def render_keypoints(rng, uv_clean, visible, sigma_px, outlier_rate, miss_rate, mirror, sizes):
    """Detector-like keypoints from noise-free pixels.

    ``uv_clean`` (C, T, H, K, 2), ``visible`` (C, T, H, K). Per observation a noise level
    σ_obs = σ·exp(N(0, 0.35)) drives both the pixel noise and the confidence
    (conf = 1 / (1 + (σ_obs / 2σ)²), then a little jitter), so confidence correlates with noise.
    Outliers: half random pixels anywhere in the image, half left/right swaps (the mirror
    keypoint's pixel). Missed detections and invisible keypoints are NaN with confidence 0.
    Returns uv, conf, outlier mask (C, T, H, K).
    """
    C, T, H, K, _ = uv_clean.shape
    s_obs = sigma_px * np.exp(rng.normal(0.0, 0.35, (C, T, H, K)))
    uv = uv_clean + s_obs[..., None] * rng.standard_normal((C, T, H, K, 2))
    conf = 1.0 / (1.0 + (s_obs / (2.0 * sigma_px)) ** 2) + rng.normal(0.0, 0.03, (C, T, H, K))
    u = rng.random((C, T, H, K))
    outlier = visible & (u < outlier_rate)
    swap = outlier & (rng.random((C, T, H, K)) < 0.5)
    swapped = uv_clean[..., mirror, :] + sigma_px * rng.standard_normal((C, T, H, K, 2))
    # a swap with itself (central keypoint) or whose mirror is invisible becomes a random pixel
    swap &= visible[..., mirror] & (np.asarray(mirror) != np.arange(K))
    rand = outlier & ~swap
    wh = np.array([[s[0], s[1]] for s in sizes], dtype=float)  # (C, 2)
    rand_uv = rng.random((C, T, H, K, 2)) * wh[:, None, None, None, :]
    uv = np.where(swap[..., None], swapped, uv)
    uv = np.where(rand[..., None], rand_uv, uv)
    conf = np.where(outlier, rng.uniform(0.35, 0.9, (C, T, H, K)), conf)
    miss = visible & ~outlier & (rng.random((C, T, H, K)) < miss_rate)
    keep = visible & ~miss
    outlier = swap | rand
    uv = np.where(keep[..., None], uv, np.nan)
    conf = np.where(keep, np.clip(conf, 0.05, 1.0), 0.0)
    return uv, conf, outlier & keep


def random_similarity(rng, scale_range=(0.3, 3.0)):
    """A random similarity ``(s, R, t)`` to express a front-end's arbitrary frame: x' = s(R x + t)."""
    s = float(np.exp(rng.uniform(np.log(scale_range[0]), np.log(scale_range[1]))))
    R = Rotation.random(random_state=rng).as_matrix()
    t = rng.normal(0.0, 3.0, 3)
    return s, R, t


def apply_similarity(sim, w_T_c):
    """Camera poses (…, 4, 4) mapped into the frame of ``sim`` = (s, R, t)."""
    s, R, t = sim
    out = np.array(w_T_c, dtype=float)
    out[..., :3, :3] = R @ out[..., :3, :3]
    out[..., :3, 3] = s * (out[..., :3, 3] @ R.T + t)
    return out


def depth_map(scene, intr: Intrinsics, w_T_c, grid=(48, 27)):
    """Depth (z in the camera frame, m) of the static scene on a coarse pixel grid.

    Returns depth (h, w) with NaN where no surface is hit, and the 2×3 affine that maps grid
    pixel coordinates (column, row) to original image pixels.
    """
    gw, gh = grid
    sx, sy = intr.width / gw, intr.height / gh
    cols, rows = np.meshgrid(np.arange(gw), np.arange(gh))
    u = (cols + 0.5) * sx - 0.5
    v = (rows + 0.5) * sy - 0.5
    rays = pixel_rays(intr, np.column_stack([u.ravel(), v.ravel()]))
    R, c = w_T_c[:3, :3], w_T_c[:3, 3]
    dirs_w = rays @ R.T
    norms = np.linalg.norm(dirs_w, axis=1)
    dist = scene.raycast(c, dirs_w / norms[:, None])
    depth = (dist / norms).reshape(gh, gw)  # rays have z = 1 in the camera frame
    depth[~np.isfinite(depth)] = np.nan
    affine = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5]])
    return depth, affine


def pixel_rays(intr: Intrinsics, uv):
    """Camera-frame rays (N, 3) with z = 1 through distorted pixels ``uv`` (N, 2)."""
    rays = undistort_pixels(intr, uv).rays
    return rays / rays[:, 2:3]


def person_mask(intr: Intrinsics, w_T_c, joints, parents, grid=(48, 27), radius=0.11):
    """Coarse mask (h, w) bool of one posed body: its bones drawn as thick lines of ``radius`` m."""
    import cv2

    gw, gh = grid
    sx, sy = intr.width / gw, intr.height / gh
    child, par = np.arange(1, len(joints)), np.asarray(parents[1:])
    pc = world_to_camera(w_T_c, joints)
    mask = np.zeros((gh, gw), np.uint8)
    front = pc[:, 2] > 0.1
    ok = front[child] & front[par]
    if not ok.any():
        return mask.astype(bool)
    uv = project(intr, w_T_c, joints).uv
    grid_uv = (uv + 0.5) / np.array([sx, sy]) - 0.5  # image pixels → grid pixels
    for a, b in zip(child[ok], par[ok]):
        r = intr.fx * radius / (0.5 * (pc[a, 2] + pc[b, 2])) / sx
        pa, pb = grid_uv[a], grid_uv[b]
        if np.all(np.abs(np.concatenate([pa, pb])) < 1e4):
            cv2.line(mask, tuple(np.round(pa * 16).astype(int)), tuple(np.round(pb * 16).astype(int)), 1,
                     thickness=max(1, int(round(2 * r))), lineType=cv2.LINE_8, shift=4)
    return mask.astype(bool)
