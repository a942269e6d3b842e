"""Closed-form alignment of up-to-scale sources into one metric, gravity-aligned world, scene
patches from depth sources, and the floor plane.

The world this stage defines (the uncalibrated setting: cameras only from DUSt3R-like poses and
SLAM-like trajectories): right-handed, **z up** (gravity −z), metres, the floor at z = 0, the
origin below the people's median position. One up-to-scale camera source frame ``d`` (e.g.
DUSt3R's) is mapped into it by a similarity ``p_w = s·R·p_d + t`` (:class:`SourceAlignment`):

1. gravity: every camera's IMU gravity (camera frame) rotated into ``d`` by that camera's
   ``d``-frame pose, averaged; documented fallbacks without IMU: the people's up direction
   (median lower body → shoulders of the triangulated keypoints), else the cameras' mean up
   (−y of cameras held upright) — each with a warning;
2. scale: the people's bone lengths, triangulated in ``d`` units, against the body model's rest
   bones at mean shape (median ratio over bones and frames; a body-size prior good to 10–15 %),
   then corrected by :func:`floor_height_scale` where metric depth sees the floor (the cameras'
   heights above the people's floor against their metric depth; the graph refines it);
3. rotation: the smallest rotation taking gravity to −z (yaw stays the source's);
4. translation: the lowest foot keypoints (5th percentile of heels / toes / ankles − ankle height)
   on z = 0, the people's median keypoint position at x = y = 0; once the floor is fitted to the
   planted feet, the world is shifted to put it exactly at z = 0.

Per-camera trajectories (SLAM, moving cameras) get their own similarity into ``d`` by Umeyama
against the ``d`` keyframes (``align_trajectory``).

Scene patches (:func:`scene_patches`): the valid, confident pixels of every depth source, mapped
to the world with the initial cameras and scales, voxelised; a voxel seen by ≥ 2 cameras is a
scene point, and each (view, voxel) pair is one patch summarised by its confidence-weighted
camera-frame centroid and mean pixel (:class:`ScenePatches`).

The floor (:func:`fit_floor`): RANSAC over the planted feet (else the scene points) with the
normal within ``max_tilt`` of up; a floor that cannot be found is reported (``None``) with a warning and the
graph then has no plane (documented fallback).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from trophies_graph.camera import undistort_pixels
from trophies_graph.errors import InputError
from trophies_graph.metrics import Similarity

#: Bones (keypoint name pairs) whose lengths give the body scale: limbs and girdles.
_BONES = (("left_hip", "left_knee"), ("right_hip", "right_knee"), ("left_knee", "left_ankle"),
          ("right_knee", "right_ankle"), ("left_shoulder", "left_elbow"), ("right_shoulder", "right_elbow"),
          ("left_elbow", "left_wrist"), ("right_elbow", "right_wrist"), ("left_shoulder", "right_shoulder"),
          ("left_hip", "right_hip"), ("left_shoulder", "left_hip"), ("right_shoulder", "right_hip"))
_FEET = ("left_heel", "right_heel", "left_big_toe", "right_big_toe", "left_small_toe", "right_small_toe",
         "left_foot_index", "right_foot_index")


@dataclass
class SourceAlignment:
    """Similarity of one source frame into the world: ``p_w = scale·R·p_src + t``."""

    scale: float
    R: np.ndarray
    t: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def similarity(self) -> Similarity:
        return Similarity(self.scale, self.R, self.t)

    @property
    def matrix(self) -> np.ndarray:
        return self.similarity.matrix

    def poses(self, src_T_c: np.ndarray) -> np.ndarray:
        """Camera poses (…,4,4) of the source mapped into the world (metric, rigid)."""
        return self.similarity.apply_poses(src_T_c)

    def points(self, p: np.ndarray) -> np.ndarray:
        return self.similarity.apply(p)

    def gtsam_parts(self) -> tuple[np.ndarray, np.ndarray, float]:
        """(R, t', s) of ``gtsam.Similarity3`` (which maps p → s·(R·p + t')): t' = t / s."""
        return self.R, self.t / self.scale, self.scale


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation R with R·a ∥ b (unit vectors; 180° about any perpendicular axis)."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    v, c = np.cross(a, b), float(a @ b)
    if c < -1 + 1e-12:
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    V = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + V + V @ V / (1.0 + c)


def _names_index(names) -> dict:
    return {n: k for k, n in enumerate(names or ())}


def bone_scale(points: np.ndarray, names, rest_points: np.ndarray) -> float:
    """Metric / source scale from bone lengths (limbs, girdles, torso sides; each seen in ≥ 3
    frames): ``points`` (T,K,3) triangulated keypoints in source units (NaN = missing),
    ``rest_points`` (K,3) the model's keypoints at rest (metres);
    :func:`trophies_graph.graph.selfcal.limb_length_scale`."""
    from trophies_graph.graph.selfcal import limb_length_scale

    k, seen = limb_length_scale(points, names, rest_points, _BONES, min_frames=3)
    if not seen:
        raise InputError("alignment: no bone of the layout was triangulated in ≥ 3 frames; the "
                         "metric scale cannot come from the people — give a metric camera source")
    return k


def gravity_from_imu(cameras, src_T_c: np.ndarray) -> np.ndarray | None:
    """Mean IMU gravity (unit, source frame) of the cameras that have it, or None.

    ``src_T_c`` (C,4,4) static poses in the source (or (C,T,4,4) per frame, matched to per-frame
    gravity when a camera has it)."""
    acc = np.zeros(3)
    n = 0
    for i, cam in enumerate(cameras):
        if cam.gravity is None:
            continue
        g = np.atleast_2d(np.asarray(cam.gravity, dtype=np.float64))
        R = np.asarray(src_T_c[i])[..., :3, :3]
        if R.ndim == 3 and len(g) == 1:
            g = np.repeat(g, len(R), axis=0)
        ok = np.isfinite(g).all(1)          # a frame without an IMU reading is NaN
        if R.ndim == 2:
            if not ok.any():
                continue
            acc += R @ g[ok].mean(0)
        else:
            m = min(len(R), len(g))
            ok = ok[:m]
            if not ok.any():
                continue
            acc += np.einsum("tij,tj->i", R[:m][ok], g[:m][ok]) / ok.sum()
        n += 1
    if n == 0 or np.linalg.norm(acc) < 1e-9:
        return None
    return acc / np.linalg.norm(acc)


def people_up(points: np.ndarray, names) -> np.ndarray | None:
    """Median up direction (unit) of triangulated people (T,K,3): lower body (ankles, else
    knees, else hips) → shoulders, over the frames that have both; None with < 3 frames."""
    idx = _names_index(names)
    if "left_shoulder" not in idx or "right_shoulder" not in idx:
        return None
    with warnings.catch_warnings():  # frames without both shoulders: NaN, dropped below
        warnings.simplefilter("ignore", RuntimeWarning)
        top = np.nanmean(points[:, [idx["left_shoulder"], idx["right_shoulder"]]], axis=1)
    for lo in ("ankle", "knee", "hip"):
        ks = [idx[f"{side}_{lo}"] for side in ("left", "right") if f"{side}_{lo}" in idx]
        if not ks:
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            d = top - np.nanmean(points[:, ks], axis=1)
        d = d[np.isfinite(d).all(1)]
        if len(d) >= 3:
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            m = np.median(d, axis=0)
            return m / np.linalg.norm(m)
    return None


def cameras_up(src_T_c: np.ndarray) -> np.ndarray:
    """Mean up direction of cameras held upright (OpenCV −y axis), (…,4,4) poses."""
    m = -np.asarray(src_T_c)[..., :3, 1].reshape(-1, 3).mean(0)
    return m / np.linalg.norm(m)


def align_source(points_by_person: list[np.ndarray], names, rest_points: np.ndarray,
                 gravity_src: np.ndarray | None, ankle_height: float, src_T_c=None) -> SourceAlignment:
    """The world similarity of a source frame from the people triangulated in it (see module);
    without gravity and upright people, the cameras' mean up (``src_T_c``, held upright)."""
    pts = [p for p in points_by_person if np.isfinite(p).any()]
    if not pts:
        raise InputError("alignment: nobody was triangulated in the up-to-scale camera source; "
                         "cannot place the world")
    scale = bone_scale(np.concatenate(pts), names, rest_points)
    fallback = gravity_src is None
    if fallback:
        up = people_up(np.concatenate(pts), names)
        if up is not None:
            warnings.warn("alignment: no IMU gravity (none in the session, or not used); the up direction comes from the "
                          "planted feet's floor where they span it, else the people (lower body → shoulders), good "
                          "to a few degrees", stacklevel=2)
        elif src_T_c is not None:
            up = cameras_up(src_T_c)
            warnings.warn("alignment: no IMU gravity and too few upright people triangulated; the up "
                          "direction is the cameras' mean up (cameras held upright)", stacklevel=2)
        else:
            raise InputError("alignment: no IMU gravity and no upright people to take it from")
        gravity_src = -up
    R = rotation_between(gravity_src, np.array([0.0, 0.0, -1.0]))
    allp = np.concatenate([p.reshape(-1, 3) for p in pts])
    w = scale * allp @ R.T
    idx = _names_index(names)
    feet = [idx[n] for n in _FEET if n in idx]
    ankles = [idx[n] for n in ("left_ankle", "right_ankle") if n in idx]
    cat = np.concatenate(pts)

    def low(idx):
        z = (scale * cat[:, idx].reshape(-1, 3) @ R.T)[:, 2] if idx else np.zeros(0)
        z = z[np.isfinite(z)]
        return np.percentile(z, 5) if len(z) >= 5 else None

    floor_z = low(feet)
    if floor_z is None:
        floor_z = low(ankles)
        floor_z = None if floor_z is None else floor_z - ankle_height
    if floor_z is None:
        floor_z = float(np.nanmin(w[:, 2]))
    centre = np.nanmedian(w, axis=0)
    t = np.array([-centre[0], -centre[1], -floor_z])
    return SourceAlignment(scale, R, t, {"gravity_from": "people/cameras" if fallback else "imu",
                                         "scale_from": "bones"})


def align_trajectory(traj_T_c: np.ndarray, key_frames: np.ndarray, d_T_c_key: np.ndarray) -> SourceAlignment:
    """Similarity mapping a per-camera trajectory (T,4,4, up to scale) onto keyframe poses of the
    source ``d``: rotation from the pose rotations (chordal mean), scale and translation from the
    camera centres (least squares); a warning when the centres cannot fix the scale."""
    key_frames = np.asarray(key_frames)
    if key_frames.max() >= len(traj_T_c):
        raise InputError(f"trajectory has {len(traj_T_c)} poses but keyframe {key_frames.max()} is needed")
    a = traj_T_c[key_frames, :3, 3]
    b = d_T_c_key[:, :3, 3]
    # rotation from the pose rotations (robust when the centres barely move)
    Rs = d_T_c_key[:, :3, :3] @ np.transpose(traj_T_c[key_frames, :3, :3], (0, 2, 1))
    U, _, Vt = np.linalg.svd(Rs.sum(0))
    R = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
    a0, b0 = a - a.mean(0), b - b.mean(0)
    den = (a0 ** 2).sum()
    s = float(np.sum(b0 * (a0 @ R.T)) / den) if den > 1e-12 else np.nan
    if not s > 0:
        warnings.warn(f"trajectory: its keyframe centres ({len(key_frames)}) do not move enough to fix its "
                      "scale against the camera source; scale 1 assumed (the graph refines it)", stacklevel=2)
        s = 1.0
    t = b.mean(0) - s * R @ a.mean(0)
    return SourceAlignment(s, R, t, {"from": "keyframes"})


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


def _view_points(src, n: int, intr):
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
            q, uv, c = _view_points(src, n, intr)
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


def fit_floor(points: np.ndarray, up=(0.0, 0.0, 1.0), *, threshold: float = 0.03, max_tilt_deg: float = 10.0,
              iterations: int = 300, min_inliers: int = 8, seed: int = 0):
    """RANSAC plane (n, d) with n·x + d = 0, n within ``max_tilt_deg`` of ``up`` and pointing up,
    refined by least squares on the inliers; the lowest such plane wins ties (a floor, not a
    table top). Returns (n, d, inlier mask) or None (with a warning) when no plane has
    ``min_inliers`` inliers."""
    P = np.asarray(points, dtype=np.float64)
    P = P[np.isfinite(P).all(1)]
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    if len(P) < max(3, min_inliers):
        warnings.warn(f"floor: {len(P)} candidate points (scene points and planted feet), need "
                      f"{max(3, min_inliers)}; no floor plane (fallback: no plane factors)", stacklevel=2)
        return None
    rng = np.random.default_rng(seed)
    cos_tilt = np.cos(np.radians(max_tilt_deg))
    best, best_score = None, (-1, 0.0)
    for _ in range(iterations):
        a, b, c = P[rng.choice(len(P), 3, replace=False)]
        n = np.cross(b - a, c - a)
        if np.linalg.norm(n) < 1e-9:
            continue
        n /= np.linalg.norm(n)
        if n @ up < 0:
            n = -n
        if n @ up < cos_tilt:
            continue
        d = -n @ a
        inl = np.abs(P @ n + d) < threshold
        score = (int(inl.sum()), d)  # more inliers; then the lower plane (larger d for n up)
        if score > best_score:
            best, best_score = (n, d, inl), score
    if best is None or best_score[0] < min_inliers:
        warnings.warn("floor: RANSAC found no near-horizontal plane with enough support; no floor "
                      "plane (fallback: no plane factors)", stacklevel=2)
        return None
    n, d, inl = best
    Q = P[inl]
    mu = Q.mean(0)
    _, _, Vt = np.linalg.svd(Q - mu)
    n = Vt[2] if Vt[2] @ up > 0 else -Vt[2]
    d = -n @ mu
    inl_all = np.zeros(len(np.asarray(points)), bool)
    finite = np.isfinite(np.asarray(points, dtype=np.float64)).all(1)
    inl_all[np.where(finite)[0]] = np.abs(P @ n + d) < threshold
    return n, float(d), inl_all


def floor_height_scale(session, w_T_c: np.ndarray, floor: tuple, *, threshold: float = 0.03,
                       max_tilt_deg: float = 10.0) -> tuple[float, dict]:
    """World scale factor k from the camera heights above the floor: metric depth against the
    people's floor.

    Per view of a metric depth source: its points, rotated into the world orientation and
    centred on the camera, give the floor (RANSAC, :func:`fit_floor`) and so the camera's metric
    height H_i; the same camera's height in the current world is h_i = n·C_i + d (``floor`` (n, d)
    from the planted feet). k = exp(mean log(H_i / h_i)) — every view's depth-scale error
    averages out. Returns (k, info); k = 1 with ``info["used"] = False`` when no view sees the
    floor (a warning says why)."""
    n_w, d_w = np.asarray(floor[0]), float(floor[1])
    ratios, per_view = [], {}
    for s_idx, src in enumerate(session.depth):
        if not src.scale_known:
            continue
        i = session.camera_index(src.camera)
        for n, t in enumerate(src.frames):
            q, _, _ = _view_points(src, n, session.cameras[i].intrinsics)
            T = w_T_c[int(t), i]
            h_i = float(n_w @ T[:3, 3] + d_w)
            if len(q) < 20 or h_i <= 0.1:
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                fl = fit_floor(q @ T[:3, :3].T, n_w, threshold=threshold, max_tilt_deg=max_tilt_deg)
            if fl is None or fl[1] <= 0:
                continue
            ratios.append(fl[1] / h_i)
            per_view[f"{s_idx}/{int(t)}"] = fl[1] / h_i
    if not ratios:
        warnings.warn("alignment: no metric depth view shows the floor; the metric scale stays the "
                      "people's (bone lengths)", stacklevel=2)
        return 1.0, {"used": False}
    k = float(np.exp(np.mean(np.log(ratios))))
    return k, {"used": True, "per_view": per_view, "spread": float(np.std(np.log(ratios)))}


@dataclass
class WorldInit:
    """Everything the alignment stage initialises (world frame of the module docstring).

    - ``w_T_c`` (T,C,4,4) initial cameras (static ones repeat), made consistent with the people;
    - ``alignments``: source frame id → :class:`SourceAlignment` (source → world), the camera
      source's frame and every per-camera trajectory frame (``slam/<camera>``);
    - ``camera_source``: the up-to-scale source the cameras came from, ``cameras_frame`` its
      frame id (the key of its alignment); ``trajectories``: camera
      index → (T,4,4) per-frame poses in the trajectory's own frame (moving cameras);
    - ``people``: h → dict(w_T_root, theta, betas) (as ``solvers.batch.initialize``);
    - ``depth_scale``: depth source index → (N,) initial per-view scale (source units → m);
    - ``scene``: :class:`ScenePatches` or None; ``floor``: (n (3,), d) or None;
    - ``w_T_c_frontend`` (T,C,4,4): the front-end's own camera poses through the final closed-form
      Sim(3) (no refinement against the people: what the front-ends alone say).
    """

    w_T_c: np.ndarray
    alignments: dict
    camera_source: str
    cameras_frame: str
    trajectories: dict
    people: dict
    depth_scale: dict
    scene: ScenePatches | None
    floor: tuple | None
    info: dict = field(default_factory=dict)
    w_T_c_frontend: np.ndarray | None = None


def _source_poses(session, source: str):
    """(frame id, per camera: static (4,4) | (frames (N,), poses (N,4,4))) of an up-to-scale
    camera source; every camera must have it and share one frame."""
    recs = []
    for cam in session.cameras:
        if not cam.has_pose(source):
            raise InputError(f"camera {cam.name!r} has no {source!r} pose; sources: {cam.pose_sources}")
        recs.append(cam.pose(source))
    frames = {r.frame for r in recs}
    if len(frames) != 1:
        raise InputError(f"camera source {source!r}: the cameras are in {len(frames)} frames "
                         f"({sorted(frames)}); one joint reconstruction is needed to place them")
    return frames.pop(), recs


def _moving_in_source(session, i: int, rec, T: int):
    """Per-frame poses (T,4,4) of moving camera i in the camera source's frame, from its own
    trajectory (any other up-to-scale per-frame source, e.g. SLAM) aligned to the keyframes."""
    cam = session.cameras[i]
    keys = rec.frames if rec.frames is not None else np.arange(len(rec.w_T_c))
    for other in cam.poses:
        if other is rec or not other.per_frame or other.frames is not None:
            continue
        traj = other.w_T_c  # one pose per frame (the Session checks it)
        A = align_trajectory(traj, keys, rec.w_T_c)
        return A.poses(traj[:T]), other
    if len(keys) == T:
        return rec.w_T_c, None
    raise InputError(f"moving camera {cam.name!r}: {rec.source!r} gives {len(keys)} keyframes of {T} "
                     "frames and there is no per-frame trajectory (e.g. 'slam') to fill the others")


def _planted_points(session, points_by_person, threshold) -> np.ndarray:
    """World sole keypoints (heels, toes) of planted feet: contact probability ≥ threshold
    (all frames' sole keypoints without contact probabilities)."""
    names = session.keypoint_names
    sole = [k for k, n in enumerate(names) if n in _FEET]
    out = []
    for h, p in enumerate(points_by_person):
        if not sole:
            break
        pts = p[:, sole]
        if session.contact is not None:
            pts = pts[np.nan_to_num(session.contact[:, h][:, sole]) >= threshold]
        out.append(pts.reshape(-1, 3))
    P = np.concatenate(out) if out else np.zeros((0, 3))
    return P[np.isfinite(P).all(1)]


def _spans_plane(cand, floor, min_spread: float = 0.25) -> bool:
    """Whether the floor's inliers (RANSAC over ``cand``) determine its normal: an rms spread of
    ≥ ``min_spread`` m along both in-plane axes (feet along one line leave it free to roll)."""
    P = np.concatenate(cand)
    P = P[np.isfinite(P).all(1)][floor[2]]
    sv = np.linalg.svd(P - P.mean(0), compute_uv=False) / np.sqrt(len(P))
    return bool(sv[1] >= min_spread)


def initialize_world(session, model, source: str = "dust3r", *, use_imu: bool = True, voxel: float = 0.3,
                     max_points: int = 250, contact_threshold: float = 0.5) -> WorldInit:
    """Initial world of the uncalibrated setting (module docstring): cameras from the
    up-to-scale ``source`` (and per-camera trajectories for moving cameras), people, depth
    scales, scene patches and the floor. ``use_imu=False`` ignores IMU gravity (up from the
    people)."""
    from trophies_graph.graph.init import _rest_keypoints, initialize_people, triangulate

    T, C = session.n_frames, session.n_cameras
    frame_id, recs = _source_poses(session, source)
    d_T_c = np.zeros((T, C, 4, 4))
    traj = {}
    for i, rec in enumerate(recs):
        if not rec.per_frame:
            d_T_c[:, i] = rec.w_T_c
        else:
            d_T_c[:, i], other = _moving_in_source(session, i, rec, T)
            if other is not None:
                if other.frame == frame_id or any(f == other.frame for f, _ in traj.values()):
                    raise InputError(f"camera {session.cameras[i].name!r}: trajectory {other.source!r} is in frame "
                                     f"{other.frame!r}, shared with another camera or the camera source; give "
                                     "each per-camera trajectory its own frame id (e.g. 'slam/<camera>')")
                traj[i] = (other.frame, other.w_T_c[:T])
    intr = [c.intrinsics for c in session.cameras]
    static = bool(np.all(session.static))
    cams_d = d_T_c[0] if static else d_T_c
    tri = [triangulate(session, cams_d, intr, h, max_spread=np.inf, max_jump=np.inf).points
           for h in range(session.n_people)]
    rest = _rest_keypoints(model, session.layout, np.zeros(model.n_betas))
    g_src = gravity_from_imu(session.cameras, np.transpose(d_T_c, (1, 0, 2, 3)) if not static else d_T_c[0]) \
        if use_imu else None
    names = session.keypoint_names
    ankle = float(np.mean([rest[k][1] for k, n in enumerate(names) if n.endswith("_ankle")])) \
        if any(n.endswith("_ankle") for n in names) else 0.08
    ankle -= float(np.min(rest[:, 1]))
    A = align_source(tri, names, rest, g_src, ankle, d_T_c)
    w_T_c = A.poses(d_T_c)
    inits = initialize_people(session, model, w_T_c[0] if static else w_T_c, intr, refine_cameras=static)
    scale_info = {"used": False}
    if any(d.scale_known for d in session.depth) and inits:
        # metric scale from the cameras' heights above the people's floor (cameras made
        # consistent with the people first: a DUSt3R camera's height is off by ~10 %)
        cams = np.asarray(inits[0].w_T_c)
        cams = np.repeat(cams[None], T, axis=0) if cams.ndim == 3 else cams
        feet = _planted_points(session, [r.points for r in inits], contact_threshold)
        fl = fit_floor(feet) if len(feet) else None
        if fl is not None:
            k, scale_info = floor_height_scale(session, cams, fl[:2])
            if scale_info["used"]:
                A = SourceAlignment(A.scale * k, A.R, A.t * k, {**A.info, "scale_from": "metric depth"})
                cams[..., :3, 3] *= k
                w_T_c = cams
                inits = initialize_people(session, model, w_T_c[0] if static else w_T_c, intr,
                                          refine_cameras=static)
    alignments = {frame_id: A}
    for i, (fid, poses) in traj.items():
        # the trajectory's similarity into the world: world ∘ (traj → d)
        B = align_trajectory(poses, np.arange(T), d_T_c[:, i])
        alignments[fid] = SourceAlignment(A.scale * B.scale, A.R @ B.R, A.scale * A.R @ B.t + A.t,
                                          {"from": "keyframes"})
    people = {h: {"w_T_root": r.w_T_root, "theta": r.theta, "betas": r.betas} for h, r in enumerate(inits)}
    if static and inits:
        w_T_c = np.repeat(np.asarray(inits[0].w_T_c)[None], T, axis=0)
    # depth scales: metric sources 1; unknown-scale views from a metric view of the same camera
    # and frame (ratio of median depths), else the camera source's scale
    depth_scale = {}
    for s_idx, src in enumerate(session.depth):
        sc = np.ones(len(src.frames))
        if not src.scale_known:
            sc[:] = A.scale
            for other in session.depth:
                if other.scale_known and other.camera == src.camera:
                    for n, t in enumerate(src.frames):
                        m = np.where(other.frames == t)[0]
                        if len(m):
                            z_o = other.values[m[0]] if other.kind == "depth" else other.values[m[0]][..., 2]
                            z_s = src.values[n] if src.kind == "depth" else src.values[n][..., 2]
                            if np.isfinite(z_o).any() and np.isfinite(z_s).any():
                                sc[n] = np.nanmedian(z_o) / np.nanmedian(z_s)
        depth_scale[s_idx] = sc
    scene = scene_patches(session, w_T_c, depth_scale, voxel=voxel, max_points=max_points) if session.depth else None
    # floor from scene points and planted feet of the initial bodies
    # floor: the planted feet of the initial bodies (the people's contact with it, precise to
    # the triangulation), else the scene points (their heights carry the depth-scale error)
    cand = []
    if session.contact is not None:
        from trophies_graph.body.kinematics import forward_kinematics

        feet = [k for k, n in enumerate(names) if n in _FEET]
        for h, r in enumerate(inits):
            if feet:
                pts = forward_kinematics(model, r.w_T_root, r.theta, r.betas, layout=session.layout).points
                p = np.nan_to_num(session.contact[:, h][:, feet]) >= contact_threshold
                cand.append(pts[:, feet][p & r.present[:, None]])
    cand = [c for c in cand if len(c)]
    from_feet = sum(len(c) for c in cand) >= 8
    if not from_feet and scene is not None:
        cand = [scene.points]
    floor = fit_floor(np.concatenate(cand)) if cand else None
    if floor is None and not cand:
        warnings.warn("floor: no scene points and no planted feet; no floor plane (fallback: no plane "
                      "factors)", stacklevel=2)
    if floor is not None:
        # one rigid move of the whole world: without IMU gravity the planted feet's plane is the
        # better up (measured on ego4: the people's up 10° off, the feet's floor 0.6°), so turn
        # its normal to +z; then put the floor at z = 0
        n, d = np.asarray(floor[0], dtype=np.float64), float(floor[1])
        M = np.eye(4)
        if from_feet and A.info["gravity_from"] != "imu" and _spans_plane(cand, floor):
            M[:3, :3] = rotation_between(n, np.array([0.0, 0.0, 1.0]))
            n = np.array([0.0, 0.0, 1.0])
            A = SourceAlignment(A.scale, A.R, A.t, {**A.info, "up_from": "floor"})
            alignments[frame_id] = A
        M[2, 3] = d / n[2]
        w_T_c = M @ w_T_c
        for p in people.values():
            p["w_T_root"] = M @ p["w_T_root"]
        if scene is not None:
            scene.points = scene.points @ M[:3, :3].T + M[:3, 3]
        alignments = {f: SourceAlignment(a.scale, M[:3, :3] @ a.R, M[:3, :3] @ a.t + M[:3, 3], a.info)
                      for f, a in alignments.items()}
        A = alignments[frame_id]
        floor = (n, d - n[2] * M[2, 3])
    return WorldInit(w_T_c, alignments, source, frame_id, {i: p for i, (_, p) in traj.items()}, people, depth_scale,
                     scene, None if floor is None else (floor[0], floor[1]),
                     {"alignment": A.info, "scale_init": A.scale, "floor_scale": scale_info, "trajectory_frames": {i: f for i, (f, _) in traj.items()}},
                     alignments[frame_id].poses(d_T_c))
