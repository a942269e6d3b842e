"""One world from the people: gravity, floor, metric scale — for every camera source.

The world every stage defines is the same: right-handed, **z up** (gravity −z), metres, the floor
at z = 0. Its cues, each a function here:

- **gravity**: cameras' IMU gravity (:func:`gravity_from_imu`), else the planted feet's floor
  (:func:`~trophies_graph.init.floor.floor_from_keypoints`, where the feet span it), else the
  people's up (lower body → shoulders, :func:`people_up`), else the cameras' mean up
  (:func:`cameras_up`, cameras held upright) — each fallback with a warning;
- **scale**: the limbs' lengths against the body model's mean adult (:func:`bone_scale`), the
  stature when the user gives it (:func:`stature`), corrected by metric depth where it sees the
  floor (:func:`floor_height_scale`: the cameras' heights above the people's floor);
- **floor**: planted feet (:mod:`~trophies_graph.init.floor`); :func:`level` turns a world so
  the floor's normal is +z and the floor is z = 0.

Two callers: the uncalibrated setting (:func:`initialize_world`: cameras from an up-to-scale
source such as DUSt3R, per-camera SLAM trajectories for moving cameras, metric depth) and cameras
from people (:func:`~trophies_graph.init.selfcal.self_calibrate`, static cameras up to a
similarity). The uncalibrated world, in order:

1. the cameras in the source's frame ``d`` (moving ones per frame from their own trajectory);
2. the closed-form similarity ``p_w = s·R·p_d + t`` (:func:`align_source`): gravity to −z (yaw
   stays the source's), the bones' scale, the lowest foot keypoints (5th percentile of soles /
   ankles − ankle height) on z = 0, the people's median keypoint position at x = y = 0;
3. the people initialised in those cameras (static cameras first made consistent with them);
4. metric depth: the scale corrected by the cameras' heights above the people's floor;
5. per-camera trajectories get their own similarity into the world (source → keyframes → world);
6. depth views' initial scales and the scene points (:mod:`~trophies_graph.init.scene`);
7. the floor from the planted feet of the initial bodies (else a RANSAC plane of the scene
   points); without IMU gravity, where the feet span it, its normal becomes +z; one rigid move of
   the whole world puts it at z = 0.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass, field

import numpy as np

from trophies_graph.body.kinematics import forward_kinematics, prepare_body
from trophies_graph.body.layouts import LIMBS, layout_names, sole_keypoints
from trophies_graph.body.model import BodyModel
from trophies_graph.errors import InputError, check_array
from trophies_graph.geometry import Similarity, exp_so3, rotation_between
from trophies_graph.init.bodyfit import rest_keypoints
from trophies_graph.init.cameras import align_trajectory, moving_in_source, source_poses
from trophies_graph.init.floor import fit_floor, floor_from_keypoints
from trophies_graph.init.people import initialize_people
from trophies_graph.init.scene import ScenePatches, scene_patches, view_points
from trophies_graph.init.triangulation import triangulate

# ============================================================================ scale


def stature(model: BodyModel, betas) -> float:
    """Standing height (m) of ``model`` with shape ``betas``: head top above the soles at rest
    (θ = 0), measured on the canonical keypoints ``head_top`` and the heels / toes (BODY_25B)."""
    names = layout_names("body25b")
    kern = prepare_body(model, "body25b", model.check_betas(betas))
    p = kern.forward_kinematics(np.eye(4)[None], np.zeros((1, kern.n_theta))).points[0]
    sole = [names.index(f"{s}_{n}") for s in ("left", "right") for n in ("heel", "big_toe", "small_toe")]
    return float(p[names.index("head_top"), 1] - p[sole, 1].min())


def limb_length_scale(points, names, rest_points, min_frames: int = 5) -> tuple[float, dict]:
    """Median over the :data:`~trophies_graph.body.layouts.LIMBS` of rest length / median observed
    length: ``points`` (…,K,3) observed keypoints (NaN = missing; every leading axis pooled),
    ``names`` their K names, ``rest_points`` (K,3) the model's keypoints at rest (metres). A limb
    counts when seen ≥ ``min_frames`` times. Returns (factor, {"a-b": observed median length});
    (nan, {}) when no limb counts."""
    P = np.asarray(points, dtype=np.float64)
    idx = {n: k for k, n in enumerate(names)}
    ratios, seen = [], {}
    for a, c in LIMBS:
        if a not in idx or c not in idx:
            continue
        L0 = float(np.linalg.norm(rest_points[idx[a]] - rest_points[idx[c]]))
        d = np.linalg.norm(P[..., idx[a], :] - P[..., idx[c], :], axis=-1).ravel()
        d = d[np.isfinite(d) & (d > 0)]
        if len(d) >= min_frames and L0 > 0:
            seen[f"{a}-{c}"] = float(np.median(d))
            ratios.append(L0 / np.median(d))
    return (float(np.median(ratios)), seen) if ratios else (float("nan"), {})


def bone_scale(points, names, rest_points, min_frames: int = 5) -> float:
    """Metric / current scale from the limbs' lengths (:func:`limb_length_scale`); raises
    :class:`InputError` when no limb was triangulated in ``min_frames`` frames."""
    k, seen = limb_length_scale(points, names, rest_points, min_frames)
    if not seen:
        raise InputError(f"bone prior: no limb ({', '.join(a + '-' + c for a, c in LIMBS)}) was triangulated in "
                         f"{min_frames} frames; the people must be seen by two cameras (or give metric cameras)")
    return k


def model_bone_scale(points, layout: str, model: BodyModel, min_frames: int = 5) -> float:
    """:func:`bone_scale` of ``points`` (T,H,K,3) of ``layout`` against ``model`` at β = 0."""
    P = check_array(points, "points (T×H×K×3)", (None, None, None, 3), finite=False)
    return bone_scale(P, layout_names(layout), rest_keypoints(model, layout, np.zeros(model.n_betas)), min_frames)


# ============================================================================ gravity and the closed form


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
    idx = {n: k for k, n in enumerate(names or ())}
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
            q, _, _ = view_points(src, n, session.cameras[i].intrinsics)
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


def align_source(points_by_person: list[np.ndarray], names, rest_points: np.ndarray,
                 gravity_src: np.ndarray | None, ankle_height: float, src_T_c=None) -> tuple[Similarity, dict]:
    """The world similarity of a source frame from the people triangulated in it (module
    docstring, 1–4): gravity (``gravity_src``, else the people's up, else the cameras' mean up
    from ``src_T_c`` held upright), the limbs' scale, the lowest feet on z = 0, the people's
    median below the origin. Returns (similarity, info: ``gravity_from``, ``scale_from``)."""
    pts = [p for p in points_by_person if np.isfinite(p).any()]
    if not pts:
        raise InputError("alignment: nobody was triangulated in the up-to-scale camera source; "
                         "cannot place the world")
    scale = bone_scale(np.concatenate(pts), names, rest_points, min_frames=3)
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
    idx = {n: k for k, n in enumerate(names)}
    feet = list(sole_keypoints(names))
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
    return Similarity(scale, R, t), {"gravity_from": "people/cameras" if fallback else "imu", "scale_from": "bones"}



# ============================================================================ levelling


def session_fps(session) -> float:
    """Frames per second from the session's times (30 without usable times)."""
    if session.times is not None and session.n_frames > 1:
        dt = np.diff(np.asarray(session.times, dtype=np.float64))
        dt = dt[np.isfinite(dt) & (dt > 0)]
        if len(dt):
            return float(1.0 / np.median(dt))
    return 30.0


def level(points: np.ndarray, session, w_T_c: np.ndarray, body_size: float) -> tuple[Similarity, np.ndarray, dict]:
    """The rigid motion taking the world of ``w_T_c`` (C,4,4) / ``points`` (T,H,K,3) to a levelled
    one: the people's floor normal → +z, the floor → z = 0, the origin below the first person's
    median position, camera 0's horizontal viewing direction → +x. Returns (motion, plane in the
    input world, floor info)."""
    plane, finfo = floor_from_keypoints(points, session.layout, fps=session_fps(session), body_size=body_size,
                                        contact=session.contact)
    n, d = plane[:3], plane[3]
    R = rotation_between(n, np.array([0.0, 0.0, 1.0]))
    view = R @ w_T_c[0, :3, 2]
    yaw = np.arctan2(view[1], view[0]) if np.hypot(view[0], view[1]) > 1e-6 else 0.0
    R = exp_so3(np.array([0.0, 0.0, -yaw])) @ R
    P = points[:, 0].reshape(-1, 3)
    P = P[np.isfinite(P[:, 0])]
    centre = np.median(P, axis=0) if len(P) else np.zeros(3)
    c = R @ centre
    t = np.array([-c[0], -c[1], d])  # R·x + t: z' = n·x + d
    return Similarity(1.0, R, t), plane, finfo


# ============================================================================ the uncalibrated world


@dataclass
class World:
    """Everything the alignment stage initialises (world frame of the module docstring).

    - ``w_T_c`` (T,C,4,4) initial cameras (static ones repeat), made consistent with the people;
    - ``alignments``: source frame id → :class:`~trophies_graph.geometry.Similarity` (source →
      world), the camera source's frame and every per-camera trajectory frame (``slam/<camera>``);
    - ``camera_source``: the up-to-scale source the cameras came from, ``cameras_frame`` its
      frame id (the key of its alignment); ``trajectories``: camera index → (T,4,4) per-frame
      poses in the trajectory's own frame (moving cameras);
    - ``people``: one :class:`~trophies_graph.init.result.PersonInit` per session person;
    - ``depth_scale``: depth source index → (N,) initial per-view scale (source units → m);
    - ``scene``: :class:`~trophies_graph.init.scene.ScenePatches` or None; ``floor``: (n (3,), d)
      or None;
    - ``w_T_c_frontend`` (T,C,4,4): the front-end's own camera poses through the final closed-form
      similarity (no refinement against the people: what the front-ends alone say).
    """

    w_T_c: np.ndarray
    alignments: dict
    camera_source: str
    cameras_frame: str
    trajectories: dict
    people: list
    depth_scale: dict
    scene: ScenePatches | None
    floor: tuple | None
    info: dict = field(default_factory=dict)
    w_T_c_frontend: np.ndarray | None = None


def _cameras_in_source(session, source: str):
    """Stage 1: (frame id, d_T_c (T,C,4,4) every camera in the source's frame, trajectories:
    camera → (trajectory frame id, (T,4,4) poses in it))."""
    T, C = session.n_frames, session.n_cameras
    frame_id, recs = source_poses(session, source)
    d_T_c = np.zeros((T, C, 4, 4))
    traj = {}
    for i, rec in enumerate(recs):
        if not rec.per_frame:
            d_T_c[:, i] = rec.w_T_c
            continue
        d_T_c[:, i], other = moving_in_source(session, i, rec, T)
        if other is not None:
            if other.frame == frame_id or any(f == other.frame for f, _ in traj.values()):
                raise InputError(f"camera {session.cameras[i].name!r}: trajectory {other.source!r} is in frame "
                                 f"{other.frame!r}, shared with another camera or the camera source; give "
                                 "each per-camera trajectory its own frame id (e.g. 'slam/<camera>')")
            traj[i] = (other.frame, other.w_T_c[:T])
    return frame_id, d_T_c, traj


def _closed_form(session, model, d_T_c, use_imu: bool) -> tuple[Similarity, dict]:
    """Stage 2: the closed-form similarity of the source frame (:func:`align_source`)."""
    intr = [c.intrinsics for c in session.cameras]
    static = bool(np.all(session.static))
    cams_d = d_T_c[0] if static else d_T_c
    tri = [triangulate(session, cams_d, intr, h, max_spread=np.inf, max_jump=np.inf).points
           for h in range(session.n_people)]
    rest = rest_keypoints(model, session.layout, np.zeros(model.n_betas))
    g_src = gravity_from_imu(session.cameras, np.transpose(d_T_c, (1, 0, 2, 3)) if not static else d_T_c[0]) \
        if use_imu else None
    names = session.keypoint_names
    ankle = float(np.mean([rest[k][1] for k, n in enumerate(names) if n.endswith("_ankle")])) \
        if any(n.endswith("_ankle") for n in names) else 0.08
    ankle -= float(np.min(rest[:, 1]))
    return align_source(tri, names, rest, g_src, ankle, d_T_c)


def _people_in(session, model, w_T_c):
    """Stage 3: the people in the cameras (T,C,4,4); static cameras made consistent first."""
    static = bool(np.all(session.static))
    return initialize_people(session, model, w_T_c[0] if static else w_T_c,
                             [c.intrinsics for c in session.cameras], refine_cameras=static)


def _planted_floor(session, points, present=None, contact_threshold: float = 0.5, model=None):
    """The people's floor (n, d) and its info from world keypoints (T,H,K,3) of the session's
    layout, or (None, None) when no foot is planted (frames outside ``present`` (H,T) ignored)."""
    P = np.array(points, dtype=np.float64)
    if present is not None:
        P[~np.asarray(present).T] = np.nan
    size = stature(model, np.zeros(model.n_betas)) if model is not None else 1.7
    try:
        plane, info = floor_from_keypoints(P, session.layout, fps=session_fps(session), body_size=size,
                                           contact=session.contact, contact_threshold=contact_threshold)
    except InputError:
        return None, None
    return (plane[:3], float(plane[3])), info


def _metric_depth(session, model, A: Similarity, people, contact_threshold: float):
    """Stage 4: the scale corrected by metric depth where it sees the people's floor. Returns
    (A, cameras (T,C,4,4) or None when unchanged, people, info)."""
    T = session.n_frames
    if not (any(d.scale_known for d in session.depth) and people):
        return A, None, people, {"used": False}
    # the cameras' heights above the people's floor (cameras made consistent with the people
    # first: a DUSt3R camera's height is off by ~10 %)
    cams = np.asarray(people[0].w_T_c)
    cams = np.repeat(cams[None], T, axis=0) if cams.ndim == 3 else cams
    fl, _ = _planted_floor(session, np.stack([r.points for r in people], axis=1), None, contact_threshold, model)
    if fl is None:
        return A, None, people, {"used": False}
    k, info = floor_height_scale(session, cams, fl)
    if not info["used"]:
        return A, None, people, info
    A = Similarity(A.s * k, A.R, A.t * k)
    cams[..., :3, 3] *= k
    return A, cams, _people_in(session, model, cams), {**info, "scale_from": "metric depth"}


def initial_depth_scales(session, A: Similarity) -> dict:
    """Stage 6a: depth source index → (N,) initial per-view scale: metric sources 1; unknown-scale
    views from a metric view of the same camera and frame (ratio of median depths), else the
    camera source's scale."""
    depth_scale = {}
    for s_idx, src in enumerate(session.depth):
        sc = np.ones(len(src.frames))
        if not src.scale_known:
            sc[:] = A.s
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
    return depth_scale


def _final_floor(session, model, people, scene, contact_threshold: float):
    """Stage 7a: the floor from the planted feet of the initial bodies, else a RANSAC plane of the
    scene points. Returns ((n, d) or None, from_feet, feet info)."""
    if session.contact is not None and len(sole_keypoints(session.keypoint_names)):
        pts = np.stack([forward_kinematics(model, r.w_T_root, r.theta, r.betas, layout=session.layout).points
                        for r in people], axis=1)
        fl, info = _planted_floor(session, pts, np.stack([r.present for r in people]), contact_threshold, model)
        if fl is not None:
            return fl, True, info
    if scene is not None:
        fl = fit_floor(scene.points)
        return (None if fl is None else (fl[0], fl[1])), False, None
    warnings.warn("floor: no scene points and no planted feet; no floor plane (fallback: no plane "
                  "factors)", stacklevel=3)
    return None, False, None


def initialize_world(session, model, source: str = "dust3r", *, use_imu: bool = True, voxel: float = 0.3,
                     max_points: int = 250, contact_threshold: float = 0.5) -> World:
    """Initial world of the uncalibrated setting (module docstring, stages 1–7): cameras from the
    up-to-scale ``source`` (and per-camera trajectories for moving cameras), people, depth scales,
    scene patches and the floor. ``use_imu=False`` ignores IMU gravity."""
    T = session.n_frames
    frame_id, d_T_c, traj = _cameras_in_source(session, source)
    A, ainfo = _closed_form(session, model, d_T_c, use_imu)
    people = _people_in(session, model, A.apply_poses(d_T_c))
    A, w_T_c, people, scale_info = _metric_depth(session, model, A, people, contact_threshold)
    if w_T_c is None:
        w_T_c = A.apply_poses(d_T_c)
    if scale_info.get("used"):
        ainfo = {**ainfo, "scale_from": "metric depth"}
    alignments = {frame_id: A}
    for i, (fid, poses) in traj.items():  # the trajectory's similarity into the world: world ∘ (traj → d)
        alignments[fid] = A.compose(align_trajectory(poses, np.arange(T), d_T_c[:, i]))
    if np.all(session.static) and people:
        w_T_c = np.repeat(np.asarray(people[0].w_T_c)[None], T, axis=0)
    depth_scale = initial_depth_scales(session, A)
    scene = scene_patches(session, w_T_c, depth_scale, voxel=voxel, max_points=max_points) if session.depth else None
    floor, from_feet, finfo = _final_floor(session, model, people, scene, contact_threshold)
    if floor is not None:
        # one rigid move of the whole world: without IMU gravity the planted feet's floor is the
        # better up where they span it, so turn its normal to +z; then put the floor at z = 0
        n, d = np.asarray(floor[0], dtype=np.float64), float(floor[1])
        M = np.eye(4)
        if from_feet and ainfo["gravity_from"] != "imu" and not finfo["weak"]:
            M[:3, :3] = rotation_between(n, np.array([0.0, 0.0, 1.0]))
            n = np.array([0.0, 0.0, 1.0])
            ainfo = {**ainfo, "up_from": "floor"}
        M[2, 3] = d / n[2]
        move = Similarity(1.0, M[:3, :3], M[:3, 3])
        w_T_c = M @ w_T_c
        people = [_moved(r, M) for r in people]
        if scene is not None:
            scene.points = move.apply(scene.points)
        alignments = {f: move.compose(a) for f, a in alignments.items()}
        floor = (n, d - n[2] * M[2, 3])
    info = {"alignment": ainfo, "scale_init": alignments[frame_id].s, "floor_scale": scale_info,
            "trajectory_frames": {i: f for i, (f, _) in traj.items()}, "floor": finfo}
    return World(w_T_c, alignments, source, frame_id, {i: p for i, (_, p) in traj.items()}, people, depth_scale,
                 scene, floor, info, alignments[frame_id].apply_poses(d_T_c))


def _moved(person, M: np.ndarray):
    """``person`` (PersonInit) with its roots, points and cameras moved by the rigid motion M (4,4)."""
    pts = person.points @ M[:3, :3].T + M[:3, 3]
    return dataclasses.replace(person, w_T_root=M @ person.w_T_root, points=pts, w_T_c=M @ person.w_T_c)


__all__ = ["World", "bone_scale", "cameras_up", "floor_height_scale", "gravity_from_imu", "initial_depth_scales",
           "initialize_world",
           "level", "limb_length_scale", "model_bone_scale", "people_up", "session_fps", "stature"]
