"""What front-ends would have told us about a synthetic scene, as a :class:`Session`.

Each front-end is simulated with the error model of its real counterpart:

- rig calibration (static presets): metric, each camera off by 1–2° and 5–10 cm (stated σ
  per axis 0.88° and 4.4 cm, the rms of those errors);
- DUSt3R-like poses (every preset): one arbitrary similarity frame (rotated, shifted, scaled),
  2–3° rotation error, 2 % (of the scene size) translation error; keyframes every 10 frames for
  moving cameras;
- SLAM-like trajectories (moving cameras): per camera its own up-to-scale frame, drifting;
- DUSt3R-like pointmaps: camera-frame points times an unknown per-view scale, 1 % noise;
  ZoeDepth-like metric depth: a per-view scale error of several percent, 1 % noise; both of the
  static scene only (person pixels are invalid) on a coarse grid;
- person masks; HMR2-like per-view bodies (depth error ~10 % along the ray); IMU gravity with
  1° noise; contact probabilities of foot keypoints.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from trophies_graph.body.model import SMPL24_JOINTS, SMPL24_PARENTS
from trophies_graph.session import BodyInit, CameraInfo, CameraPoses, DepthSource, PersonMasks, Session
from trophies_graph.synth import render

_DEG = np.pi / 180.0


def _rotation_error(rng, shape, lo_deg, hi_deg):
    """Random rotations (shape…, 3, 3) with angles uniform in [lo, hi] degrees."""
    n = int(np.prod(shape)) if shape else 1
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    ang = rng.uniform(lo_deg, hi_deg, n) * _DEG
    return Rotation.from_rotvec(axis * ang[:, None]).as_matrix().reshape(tuple(shape) + (3, 3))


def _offset(rng, shape, lo, hi):
    n = int(np.prod(shape)) if shape else 1
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return (d * rng.uniform(lo, hi, n)[:, None]).reshape(tuple(shape) + (3,))


def _compose_error(T, dR, dt):
    out = np.array(T, dtype=float)
    out[..., :3, :3] = dR @ out[..., :3, :3]
    out[..., :3, 3] = out[..., :3, 3] + dt
    return out


def _slam_trajectory(rng, w_T_c, scale):
    """A drifting, up-to-scale trajectory: first pose at the origin, random-walk drift."""
    T = len(w_T_c)
    first_inv = np.linalg.inv(w_T_c[0])
    rel = first_inv @ w_T_c  # poses relative to the first frame (metric)
    drift_R = np.cumsum(rng.normal(0.0, 0.02 * _DEG, (T, 3)), axis=0)
    drift_t = np.cumsum(rng.normal(0.0, 0.0015, (T, 3)), axis=0)
    out = _compose_error(rel, Rotation.from_rotvec(drift_R).as_matrix(), drift_t)
    out[:, :3, 3] *= scale
    return out


def build_session(truth, extras, m) -> Session:
    rng, cfg, intr, static, worn_by = m["rng"], m["cfg"], m["intr"], m["static"], m["worn_by"]
    scene, names = m["scene"], m["names"]
    C, T = truth.w_T_c.shape[1], truth.n_frames
    H = len(truth.people)
    w_T_c = truth.w_T_c
    cam_names = truth.camera_names
    centers = w_T_c[0, :, :3, 3]
    scene_size = max(1.0, float(np.linalg.norm(centers - centers.mean(0), axis=1).max()))

    # ------------------------------------------------------------ camera poses
    sim = render.random_similarity(rng)
    s_d, R_d, t_d = sim
    extras["dust3r_sim"] = np.concatenate([[s_d], Rotation.from_matrix(R_d).as_rotvec(), t_d])
    key = np.arange(0, T, 10)
    cameras = []
    gravity_w = truth.gravity
    for i in range(C):
        poses = []
        if static[i]:
            rig = _compose_error(w_T_c[0, i], _rotation_error(rng, (), 1.0, 2.0), _offset(rng, (), 0.05, 0.10))
            # stated σ per axis = the rms of the error per axis: angle U(1°, 2°) → 0.88°,
            # offset U(5, 10) cm → 4.4 cm
            poses.append(CameraPoses("rig", rig, 0.88 * _DEG, 0.044))
            d = _compose_error(w_T_c[0, i], _rotation_error(rng, (), 2.0, 3.0),
                               _offset(rng, (), 0.0, 0.04 * scene_size))
            poses.append(CameraPoses("dust3r", render.apply_similarity(sim, d), 2.5 * _DEG,
                                     0.02 * scene_size * s_d, up_to_scale=True, frame="dust3r"))
        else:
            d = _compose_error(w_T_c[key, i], _rotation_error(rng, (len(key),), 2.0, 3.0),
                               _offset(rng, (len(key),), 0.0, 0.04 * scene_size))
            poses.append(CameraPoses("dust3r", render.apply_similarity(sim, d), 2.5 * _DEG,
                                     0.02 * scene_size * s_d, up_to_scale=True, frame="dust3r", frames=key))
            scale = float(np.exp(rng.uniform(np.log(0.3), np.log(3.0))))
            poses.append(CameraPoses("slam", _slam_trajectory(rng, w_T_c[:, i], scale), 0.5 * _DEG,
                                     0.01 * scale, up_to_scale=True, frame=f"slam/{cam_names[i]}"))
        # IMU gravity in the camera frame, 1° noise
        R_wc = w_T_c[:, i, :3, :3] if not static[i] else w_T_c[:1, i, :3, :3]
        g_c = np.einsum("tji,j->ti", R_wc, gravity_w)
        g_c = np.einsum("tij,tj->ti", _rotation_error(rng, (len(g_c),), 0.0, 1.0 * np.sqrt(2)), g_c)
        g_c /= np.linalg.norm(g_c, axis=1, keepdims=True)
        cameras.append(CameraInfo(cam_names[i], intr[i], bool(static[i]), tuple(poses),
                                  g_c[0] if static[i] else g_c, 1.0 * _DEG, worn_by[i]))

    # ------------------------------------------------------------ masks
    grid = cfg.depth_grid
    parents = np.asarray(SMPL24_PARENTS)
    masks, labels_all = [], np.zeros((C, T, grid[1], grid[0]), np.uint8)
    for i in range(C):
        for t in range(T):
            for h in range(H):
                if worn_by[i] == truth.people[h].person_id:
                    continue
                mk = render.person_mask(intr[i], w_T_c[t, i], truth.people[h].joints[t], parents, grid)
                labels_all[i, t][mk & (labels_all[i, t] == 0)] = h + 1
        affine = np.array([[intr[i].width / grid[0], 0.0, 0.5 * intr[i].width / grid[0] - 0.5],
                           [0.0, intr[i].height / grid[1], 0.5 * intr[i].height / grid[1] - 0.5]])
        masks.append(PersonMasks(cam_names[i], np.arange(T), labels_all[i], affine))

    # ------------------------------------------------------------ depth / pointmaps
    depth = []
    pm_scales, md_scales = [], []
    for i in range(C):
        frames = np.array([0]) if static[i] else key
        pm_vals, pm_conf, md_vals, md_conf = [], [], [], []
        s_view = np.exp(rng.normal(0.0, 0.15, len(frames))) * s_d
        e_view = 1.0 + rng.normal(0.0, 0.04, len(frames))
        for n, t in enumerate(frames):
            d, affine = render.depth_map(scene, intr[i], w_T_c[t, i], grid)
            d[labels_all[i, t] > 0] = np.nan
            ok = np.isfinite(d)
            gh, gw = d.shape
            cols, rows = np.meshgrid(np.arange(gw), np.arange(gh))
            uv = np.stack([cols, rows], -1).reshape(-1, 2) @ affine[:, :2].T + affine[:, 2]
            rays = render.pixel_rays(intr[i], uv).reshape(gh, gw, 3)
            noisy = d * (1.0 + rng.normal(0.0, 0.01, d.shape))
            pts = rays * noisy[..., None] * s_view[n]
            pts[~ok] = np.nan
            pm_vals.append(pts)
            pm_conf.append(np.where(ok, 1.0 + 2.0 * rng.random(d.shape) / (1.0 + 0.1 * np.nan_to_num(d)), 0.0))
            md = d * e_view[n] * (1.0 + rng.normal(0.0, 0.01, d.shape))
            md_vals.append(np.where(ok, md, np.nan))
            md_conf.append(np.where(ok, 1.0, 0.0))
        depth.append(DepthSource("dust3r", cam_names[i], "pointmap", frames, np.stack(pm_vals),
                                 np.stack(pm_conf), affine, False, 0.01))
        depth.append(DepthSource("zoedepth", cam_names[i], "depth", frames, np.stack(md_vals),
                                 np.stack(md_conf), affine, True, 0.04))
        pm_scales.append(s_view)
        md_scales.append(e_view)
    extras["depth_scale"] = np.stack(pm_scales)
    extras["metric_depth_scale"] = np.stack(md_scales)

    # ------------------------------------------------------------ per-view bodies (HMR2-like)
    B = len(truth.people[0].betas)
    c_T_root = np.full((C, T, H, 4, 4), np.nan)
    theta = np.full((C, T, H, 69), np.nan)
    betas = np.full((C, T, H, B), np.nan)
    rot_sigma = np.full((C, T, H), np.nan)
    trans_sigma = np.full((C, T, H, 3), np.nan)
    theta_sigma = np.full((C, T, H), np.nan)
    betas_sigma = np.full((C, T, H), np.nan)
    seen = extras["visible"].sum(axis=-1) >= 6  # (C, T, H)
    # a SMPL-family regressor's θ: the T-pose convention (the truth θ for the built-in body)
    theta_ref = m.get("theta_reference") or [p.theta for p in truth.people]
    for i in range(C):
        c_T_w = np.linalg.inv(w_T_c[:, i])
        for h, p in enumerate(truth.people):
            ok = seen[i, :, h]
            n = int(ok.sum())
            if n == 0:
                continue
            gt = (c_T_w @ p.w_T_root)[ok]
            z = gt[:, 2, 3]
            dt = np.column_stack([rng.normal(0, 0.02, n), rng.normal(0, 0.02, n), rng.normal(0, 0.10, n) * z])
            c_T_root[i, ok, h] = _compose_error(gt, _rotation_error(rng, (n,), 0.0, 8.0), dt)
            theta[i, ok, h] = theta_ref[h][ok] + rng.normal(0.0, 0.08, (n, 69))
            betas[i, ok, h] = p.betas + rng.normal(0.0, 0.5, (n, B))
            rot_sigma[i, ok, h] = 5.0 * _DEG
            trans_sigma[i, ok, h] = np.column_stack([np.full(n, 0.02), np.full(n, 0.02), 0.10 * z])
            theta_sigma[i, ok, h] = 0.08
            betas_sigma[i, ok, h] = 0.5
    body_init = BodyInit(truth.people[0].model, c_T_root, theta, betas, rot_sigma, trans_sigma,
                         theta_sigma, betas_sigma)

    # ------------------------------------------------------------ contact probabilities
    foot_of = {}
    for k, n in enumerate(names):
        for side in ("left", "right"):
            if n.startswith(side) and any(n.endswith(x) for x in ("ankle", "heel", "toe", "foot_index")):
                foot_of[k] = SMPL24_JOINTS.index(f"{side}_ankle")
    label = np.zeros((T, H, len(names)), bool)
    for h, p in enumerate(truth.people):
        for k, j in foot_of.items():
            label[:, h, k] = p.contact[:, j]
    prob = np.zeros(label.shape)
    feet = np.array(sorted(foot_of))
    if len(feet):
        noisy = np.where(label[..., feet], 0.85, 0.1) + rng.normal(0.0, 0.1, label[..., feet].shape)
        prob[..., feet] = np.clip(noisy, 0.0, 1.0)
    extras["contact_keypoints"] = label

    return Session(
        tuple(cameras), tuple(p.person_id for p in truth.people), cfg.layout, m["uv"], m["conf"],
        times=truth.times, masks=tuple(masks), depth=tuple(depth), body_init=body_init, contact=prob,
        info={"generator": "trophies_graph.synth", "preset": m.get("preset", ""),
              "fps": cfg.fps, "sigma_px": cfg.sigma_px, "outlier_rate": cfg.outlier_rate,
              "miss_rate": cfg.miss_rate},
    )
