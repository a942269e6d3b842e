"""Initial bodies for the batch solver: robust triangulation, skeleton IK, gap filling.

Cameras are given (metric ``w_T_c``, camera → world, OpenCV axes; static (C,4,4) or moving
(T,C,4,4)) together with their :class:`~trophies_graph.camera.Intrinsics`. Per person:

1. :func:`triangulate` — every keypoint in every frame from all cameras at once: every pair of
   views proposes a point (least-squares ray intersection on undistorted normalised
   coordinates), the proposal with the best truncated reprojection score (MSAC, threshold in
   pixels) wins among those that are plausible (near the body, near the same keypoint in the
   neighbouring frames), then confidence- and depth-weighted refits over its inliers. Inliers
   are selected with cameras made mutually consistent by a small per-camera correction, so that
   a rig calibration a degree off does not turn good detections into outliers. Vectorised over
   frames × keypoints × pairs in numpy.
2. :func:`fit_body` — inverse kinematics of the skeleton to those points: root by weighted Kabsch
   of the torso keypoints against the rest pose, limbs by aligning rest bones to the observed
   bone directions (swing), then batched Levenberg–Marquardt over all frames at once (one
   root [ω, v] + θ system per frame, the shape β shared and eliminated by a Schur complement),
   anatomical priors on the unobservable joints (spine, neck, collars) and robust
   (Huber → Cauchy) reweighting.
3. Gap filling — frames without a triangulated fit fall back to the session's per-view body
   estimates (``session.body_init``, most confident view, mapped to the world by ``w_T_c``) or
   to interpolation over time (slerp / linear root, linear θ), whichever is more accurate there,
   and are refined against one view's 2D keypoints when it has enough (MAP with a prior on the
   root from that source); before the first / after the last good frame the nearest is held.
4. :func:`initialize_people` — the entry point a problem builder calls; one :class:`InitResult`
   per person.

Frames: world right-handed z up; the root pose maps the canonical body frame (+y up, +z forward,
+x left) into the world. Units: metres, radians, pixels. float64 throughout.
"""

from __future__ import annotations

import contextlib
import functools
import time
from dataclasses import dataclass, field
from itertools import combinations
from typing import Callable, NamedTuple, Sequence

import numpy as np

from trophies_graph.body.kinematics import active_theta, prepare_body
from trophies_graph.body.model import BodyModel
from trophies_graph.body.so3 import as_pose_array, check_poses, exp_so3, log_so3
from trophies_graph.camera import Intrinsics, undistort_pixels
from trophies_graph.errors import InputError, check_array

#: Per-frame source labels of :class:`InitResult`, in order of preference.
SOURCES: tuple[str, ...] = ("triangulated", "body_init", "interpolated", "none")

#: Joints whose keypoints fix the root orientation (Kabsch against the rest pose).
TORSO_JOINTS: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "spine2", "spine3", "neck",
    "left_collar", "right_collar", "left_shoulder", "right_shoulder",
)

_N_ROOT = 6

#: Prior one-sigma (rad) of each joint's local rotation θ_j around 0 (SMPL-24 names; other joints
#: 1 rad). The spine, neck and collar joints are unobservable from detector keypoints (a spine bend
#: trades against the root's pitch and the shape), so they get anatomical ranges; wrists and hands
#: carry no keypoint in most layouts.
THETA_PRIOR_SIGMA: dict[str, float] = {
    "spine1": 0.25, "spine2": 0.25, "spine3": 0.25, "neck": 0.3, "head": 0.4,
    "left_collar": 0.15, "right_collar": 0.15, "left_wrist": 0.5, "right_wrist": 0.5,
    "left_hand": 0.3, "right_hand": 0.3, "left_foot": 0.3, "right_foot": 0.3,
}


def theta_prior_sigma(model: BodyModel, default: float = 1.0) -> np.ndarray:
    """(3(J−1),) prior sigma (rad) per θ entry from :data:`THETA_PRIOR_SIGMA`."""
    return np.repeat([THETA_PRIOR_SIGMA.get(n, default) for n in model.joint_names[1:]], 3).astype(np.float64)


def _col_index(cols: np.ndarray):
    """A slice when ``cols`` is one contiguous run (fast views), else the index array."""
    if len(cols) and (np.diff(cols) == 1).all():
        return slice(int(cols[0]), int(cols[-1]) + 1)
    return cols


# ============================================================================ small helpers


def _one_blas_thread(fn):
    """Run ``fn`` with BLAS limited to one thread when threadpoolctl is installed: the hot loops
    are thousands of tiny (≈ 60×60) matrix products and solves, where OpenBLAS threads only add
    overhead when the cores are busy (static4 T=300 on 2 cores shared with another process:
    0.36–0.45 s with one thread against 0.6–0.67 s with two; no difference on an idle machine)."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            from threadpoolctl import threadpool_limits
        except ImportError:
            ctx = contextlib.nullcontext()
        else:
            ctx = threadpool_limits(1, "blas")
        with ctx:
            return fn(*args, **kwargs)
    return wrapper


def _person_index(session, person) -> int:
    if isinstance(person, str):
        return session.person_index(person)
    if isinstance(person, (int, np.integer)) and not isinstance(person, bool):
        if not 0 <= int(person) < session.n_people:
            raise InputError(f"person: index {int(person)} out of range (session has {session.n_people} people: "
                             f"{list(session.people)})")
        return int(person)
    raise InputError(f"person: expected a person id (str) or index (int), got {type(person).__name__}")


def camera_poses(session, source: str = "rig") -> np.ndarray:
    """Metric initial camera poses of ``source`` from the session: (C,4,4) when every camera is
    static, else (T,C,4,4) (static cameras repeated). Raises InputError for a camera without that
    source, an up-to-scale source or a partial (keyframe) trajectory."""
    C, T = session.n_cameras, session.n_frames
    poses = []
    for cam in session.cameras:
        p = cam.pose(source)
        if p.up_to_scale:
            raise InputError(f"camera {cam.name!r}: pose source {source!r} is up to scale; initialisation "
                             "needs metric cameras (align the source first)")
        if p.per_frame and p.frames is not None:
            raise InputError(f"camera {cam.name!r}: pose source {source!r} covers only {len(p.frames)} of {T} "
                             "frames; interpolate the trajectory first")
        poses.append(p.w_T_c)
    if all(p.ndim == 2 for p in poses):
        return np.stack(poses)
    return np.stack([np.broadcast_to(p, (T, 4, 4)) for p in poses], axis=1)


def _check_cameras(w_T_c, intrinsics, C: int, T: int) -> tuple[np.ndarray, list[Intrinsics]]:
    """(C, Tc, 4, 4) camera poses (Tc = 1 static or T) and the list of C intrinsics."""
    a = np.asarray(as_pose_array(w_T_c))
    if a.ndim == 3:
        cams = check_poses(a, "camera poses w_T_c (C×4×4 static)", (C,))[:, None]
    elif a.ndim == 4:
        cams = check_poses(a, "camera poses w_T_c (T×C×4×4 moving)", (T, C)).transpose(1, 0, 2, 3)
    else:
        raise InputError(f"camera poses w_T_c: expected shape {C}×4×4 (static) or {T}×{C}×4×4 (moving), "
                         f"got {'×'.join(map(str, a.shape))}")
    if isinstance(intrinsics, Intrinsics):
        intrinsics = [intrinsics]
    intr = list(intrinsics)
    if len(intr) != C:
        raise InputError(f"intrinsics: expected {C} (one per camera), got {len(intr)}")
    for i, k in enumerate(intr):
        if not isinstance(k, Intrinsics):
            raise InputError(f"intrinsics[{i}]: expected an Intrinsics, got {type(k).__name__}")
    return np.ascontiguousarray(cams), intr


def _solve3(A: np.ndarray, b: np.ndarray, min_ndet: float) -> tuple[np.ndarray, np.ndarray]:
    """Solve symmetric 3×3 systems A x = b (..., 3, 3), (..., 3) by the adjugate.

    Returns x and ok, ok False where det(A)/(tr A/3)³ ≤ ``min_ndet`` (near-parallel rays); x is
    NaN there.
    """
    a00, a01, a02 = A[..., 0, 0], A[..., 0, 1], A[..., 0, 2]
    a11, a12, a22 = A[..., 1, 1], A[..., 1, 2], A[..., 2, 2]
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    tr = (a00 + a11 + a22) / 3.0
    with np.errstate(invalid="ignore", divide="ignore"):
        ok = np.isfinite(det) & (tr > 0) & (det > min_ndet * tr ** 3)
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), np.nan)
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    x = np.stack([c00 * b0 + c01 * b1 + c02 * b2,
                  c01 * b0 + c11 * b1 + c12 * b2,
                  c02 * b0 + c12 * b1 + c22 * b2], axis=-1) * inv[..., None]
    return x, ok


def _to_camera(X: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Camera-frame coordinates of world points: p_c = Rᵀ (X − t), elementwise broadcasting.

    X (..., 3); R (..., 3, 3) and t (..., 3) broadcastable against X's leading dims.
    """
    d0, d1, d2 = X[..., 0] - t[..., 0], X[..., 1] - t[..., 1], X[..., 2] - t[..., 2]
    xc = d0 * R[..., 0, 0] + d1 * R[..., 1, 0] + d2 * R[..., 2, 0]
    yc = d0 * R[..., 0, 1] + d1 * R[..., 1, 1] + d2 * R[..., 2, 1]
    zc = d0 * R[..., 0, 2] + d1 * R[..., 1, 2] + d2 * R[..., 2, 2]
    return xc, yc, zc


# ============================================================================ triangulation


@dataclass(frozen=True)
class Triangulation:
    """Robust multi-view triangulation of one person (T frames, K keypoints, C cameras).

    - ``points`` (T,K,3) world metres, NaN where fewer than ``min_views`` consistent views;
    - ``inliers`` (C,T,K) bool: observations that support the point (False where missing);
    - ``n_views`` (T,K) observed views, ``n_inliers`` (T,K) supporting views;
    - ``reproj_px`` (T,K) RMS reprojection error over the inliers (px, undistorted image; NaN
      without a point);
    - ``weights`` (T,K) fit weights: Σ of inlier conf² / 2 (≈ inverse variance; two confident
      views ≈ 1), 0 without a point;
    - ``xy`` (C,T,K,2) undistorted normalised coordinates (x/z, y/z) of the observations, NaN
      where missing (reused by single-view refinement).
    """

    points: np.ndarray
    inliers: np.ndarray
    n_views: np.ndarray
    n_inliers: np.ndarray
    reproj_px: np.ndarray
    weights: np.ndarray
    xy: np.ndarray


def _undistort_all(uv: np.ndarray, obs: np.ndarray, intr: list[Intrinsics]) -> tuple[np.ndarray, np.ndarray]:
    """Normalised undistorted coordinates (C,T,K,2) (NaN where missing / not invertible)."""
    xy = np.full(uv.shape, np.nan)
    ok = obs.copy()
    for i, k in enumerate(intr):
        m = obs[i]
        if not m.any():
            continue
        und = undistort_pixels(k, uv[i][m])
        good = und.converged
        xyi = np.empty((int(m.sum()), 2))
        xyi[:, 0] = (und.uv[:, 0] - k.cx) / k.fx
        xyi[:, 1] = (und.uv[:, 1] - k.cy) / k.fy
        xyi[~good] = np.nan
        xy[i][m] = xyi
        sub = ok[i]
        sub[m] = good
    return xy, ok


@_one_blas_thread
def triangulate(session, w_T_c, intrinsics, person, *, threshold_px: float = 15.0, min_views: int = 2,
                self_calibrate: bool = True, min_angle_deg: float = 2.0, max_spread: float = 1.5,
                max_jump: float = 0.15, max_pairs: int = 45) -> Triangulation:
    """Robust multi-view triangulation of every keypoint of ``person`` in every frame.

    ``session``: a :class:`~trophies_graph.session.Session` (uv (C,T,H,K,2) px, NaN = missing;
    conf (C,T,H,K)); ``w_T_c`` (C,4,4) static or (T,C,4,4) moving cameras (camera → world, m);
    ``intrinsics`` list of C :class:`Intrinsics`; ``person`` id or index.

    Hypotheses from every pair of views (the first ``max_pairs`` pairs): the point minimising
    Σ‖(I − d dᵀ)(X − c)‖² over the two rays (d world direction, c camera centre), rejected if the
    rays meet at less than ``min_angle_deg``, behind a camera, farther than ``max_spread`` m from
    the frame's body centre (median of its well-supported points), or farther than ``max_jump`` m
    from the same keypoint's median over frames t±1, t±2 (when ≥ 2 of them have a point: this
    settles two-view ties such as a left/right swap seen by two cameras). Score = Σ over observed
    views of min(e², τ²), e the reprojection error (px, undistorted), τ = ``threshold_px``. The
    best hypothesis's inliers (e < τ) are refitted with weights conf²/depth² (≈ inverse-variance
    weighted squared reprojection error), twice, re-selecting inliers. Points with fewer than
    ``min_views`` inliers are NaN.

    ``self_calibrate`` (static cameras, C ≥ 3): calibration errors of a few degrees / centimetres
    give every camera a systematic reprojection error larger than τ (the synthetic rig: 15–31 px).
    A small pose correction per camera is then estimated by a bundle adjustment of the cameras on up
    to 100 frames (points eliminated, a weak prior towards the given poses) and used **only to
    select inliers**; the returned points are refitted over those inliers
    with the given cameras, and ``reproj_px`` is measured against the given cameras.
    """
    from trophies_graph.session import Session

    if not isinstance(session, Session):
        raise InputError(f"session: expected a trophies_graph Session, got {type(session).__name__}")
    h = _person_index(session, person)
    C, T = session.n_cameras, session.n_frames
    cams, intr = _check_cameras(w_T_c, intrinsics, C, T)
    uv = session.uv[:, :, h]
    conf = np.asarray(session.conf[:, :, h], dtype=np.float64)
    xy, obs = _undistort_all(uv, ~np.isnan(uv[..., 0]), intr)
    return _triangulate_xy(xy, obs, conf, cams, intr, threshold_px=threshold_px, min_views=min_views,
                           self_calibrate=self_calibrate, min_angle_deg=min_angle_deg, max_spread=max_spread,
                           max_jump=max_jump, max_pairs=max_pairs)


class _Views:
    """Ray geometry of C cameras for the observations xy (C,T,K,2): rotations R (C,Tc,1,3,3),
    centres (C,Tc,1,3), world unit rays d (C,T,K,3), Q = I − d dᵀ and q = Q·centre."""

    def __init__(self, xy, obs, cams, f):
        C, T, K = obs.shape
        self.xy, self.obs, self.f = xy, obs, f
        self.R = cams[:, :, None, :3, :3]
        self.ctr = cams[:, :, None, :3, 3]
        ray = np.concatenate([np.nan_to_num(xy), np.ones((C, T, K, 1))], axis=-1)
        ray /= np.linalg.norm(ray, axis=-1, keepdims=True)
        R = self.R
        d = np.stack([R[..., i, 0] * ray[..., 0] + R[..., i, 1] * ray[..., 1] + R[..., i, 2] * ray[..., 2]
                      for i in range(3)], axis=-1)
        self.Q = np.eye(3) - d[..., :, None] * d[..., None, :]
        self.q = np.einsum("ctkij,ctkj->ctki", self.Q, np.broadcast_to(self.ctr, (C, T, K, 3)))

    def reproject(self, X):
        """Pixel errors e and depths z (…, C, T, K) of points X (…, T, K, 3); e = inf where the
        view is missing or the point is not in front of it."""
        xc, yc, zc = _to_camera(X[..., None, :, :, :], self.R, self.ctr)
        with np.errstate(invalid="ignore", divide="ignore"):
            iz = 1.0 / zc
            ex = (xc * iz - self.xy[..., 0]) * self.f[..., 0]
            ey = (yc * iz - self.xy[..., 1]) * self.f[..., 1]
            e = np.sqrt(ex * ex + ey * ey)
            e = np.where(self.obs & (zc > 1e-6), e, np.inf)
        return e, zc

    def refit(self, w_obs, inl, z, min_ndet):
        """Weighted least-squares point over the inlier views, weights w_obs/z²: (T,K,3), ok."""
        with np.errstate(invalid="ignore", divide="ignore"):
            w = np.where(inl, w_obs / np.maximum(np.nan_to_num(z, nan=1.0), 1e-3) ** 2, 0.0)
        A = np.einsum("ctk,ctkij->tkij", w, self.Q)
        b = np.einsum("ctk,ctki->tki", w, self.q)
        X, ok = _solve3(A, b, min_ndet)
        return X, ok & (inl.sum(axis=0) >= 2)


def _masked_median(v: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Median over axis 1 of v (T,K,…) restricted to mask (T,K); NaN where a row has none."""
    m = mask.reshape(mask.shape + (1,) * (v.ndim - 2))
    srt = np.sort(np.where(m, v, np.inf), axis=1)
    n = mask.sum(1)
    lo = np.take_along_axis(srt, np.maximum((n - 1) // 2, 0).reshape((-1, 1) + (1,) * (v.ndim - 2)), 1)[:, 0]
    hi = np.take_along_axis(srt, np.maximum(n // 2, 0).reshape((-1, 1) + (1,) * (v.ndim - 2)), 1)[:, 0]
    out = 0.5 * (lo + hi)
    out[n == 0] = np.nan
    return out


def _frame_centre(X, support):
    """Per-frame median (T,3) of the points with ``support`` (T,K) (all points if none)."""
    fin = np.isfinite(X[..., 0])
    use = fin & support
    use = np.where(use.any(1, keepdims=True), use, fin)
    return _masked_median(X, use)


def _temporal_reference(X: np.ndarray, half: int = 2) -> np.ndarray:
    """Per (t, k) the median (T,K,3) of the same keypoint in frames t−half…t+half without t itself,
    NaN where fewer than two of them have a point."""
    T = len(X)
    offs = [o for o in range(-half, half + 1) if o != 0]
    stack = np.full((len(offs),) + X.shape, np.nan)
    for n, o in enumerate(offs):
        if o < 0:
            stack[n, -o:] = X[:T + o]
        else:
            stack[n, :T - o] = X[o:]
    st = stack.transpose(1, 0, 2, 3).reshape(T, len(offs), -1)  # (T, W, K·3)
    fin = np.isfinite(st[..., 0::3])  # (T, W, K)
    fin = np.repeat(fin, 3, axis=-1)
    srt = np.sort(np.where(fin, st, np.inf), axis=1)
    n = fin.sum(1)  # (T, K·3)
    lo = np.take_along_axis(srt, np.maximum((n - 1) // 2, 0)[:, None], 1)[:, 0]
    hi = np.take_along_axis(srt, np.maximum(n // 2, 0)[:, None], 1)[:, 0]
    med = np.where(n >= 2, 0.5 * (lo + hi), np.nan)
    return med.reshape(X.shape)


def _ransac(V: _Views, w_obs, tau, min_ndet, max_pairs, max_spread, max_jump=np.inf, refits=2):
    """Pair hypotheses → MSAC selection (with the body-spread and temporal checks) → inlier refits.

    Returns X (T,K,3) (NaN without ≥ 2 inliers), inliers (C,T,K), errors e and depths z (C,T,K).
    """
    C = V.obs.shape[0]
    pairs = list(combinations(range(C), 2))[:max_pairs]
    a_idx = np.array([p[0] for p in pairs])
    b_idx = np.array([p[1] for p in pairs])
    X_h, ok_h = _solve3(V.Q[a_idx] + V.Q[b_idx], V.q[a_idx] + V.q[b_idx], min_ndet)  # (P,T,K,3)
    ok_h &= V.obs[a_idx] & V.obs[b_idx]
    e_h, z_h = V.reproject(X_h)  # (P,C,T,K)
    pr = np.arange(len(pairs))
    ok_h &= (z_h[pr, a_idx] > 0) & (z_h[pr, b_idx] > 0)
    score = np.where(V.obs, np.minimum(e_h, tau) ** 2, 0.0).sum(axis=1)
    n_sup = (e_h < tau).sum(axis=1)

    def select(valid):
        sc = np.where(valid, score, np.inf)
        best = np.argmin(sc, axis=0)
        have = np.isfinite(np.take_along_axis(sc, best[None], 0)[0])
        return best, have

    best, have = select(ok_h)
    if np.isfinite(max_spread):
        Xb = np.take_along_axis(X_h, best[None, ..., None], 0)[0]
        sup = np.take_along_axis(n_sup, best[None], 0)[0] >= 3
        centre = _frame_centre(np.where(have[..., None], Xb, np.nan), sup)
        with np.errstate(invalid="ignore"):
            far = np.linalg.norm(X_h - centre[None, :, None], axis=-1) > max_spread
        ok_h &= ~far
        best, have = select(ok_h)
    if np.isfinite(max_jump) and len(V.obs[0]) > 2:
        Xb = np.take_along_axis(X_h, best[None, ..., None], 0)[0]
        ref = _temporal_reference(np.where(have[..., None], Xb, np.nan))
        with np.errstate(invalid="ignore"):
            jump = np.linalg.norm(X_h - ref[None], axis=-1) > max_jump  # False where no reference
        best, have = select(ok_h & ~jump)
    X = np.take_along_axis(X_h, best[None, ..., None], 0)[0]
    e = np.take_along_axis(e_h, best[None, None], 0)[0]
    z = np.take_along_axis(z_h, best[None, None], 0)[0]
    inl = (e < tau) & have[None]
    X[~have] = np.nan
    for _ in range(refits):
        Xn, ok = V.refit(w_obs, inl, z, min_ndet)
        X = np.where(ok[..., None], Xn, np.nan)
        e, z = V.reproject(X)
        inl = (e < tau) & ok[None]
    return X, inl, e, z


def _consistent_cameras(V: _Views, cams, X, inl, w_obs, iters: int = 4, huber_px: float = 10.0,
                        sigma_rot: float = 0.05, sigma_trans: float = 0.2):
    """Small bundle adjustment: corrections w_T_c·Exp(ξ_c) of static cameras (C,1,4,4) that make
    the inlier observations ``inl`` of the points X (T,K,3) consistent.

    Gauss–Newton on the reprojection errors (px, Huber at ``huber_px``, weights ``w_obs``) over
    the C camera corrections and every point with ≥ 2 inliers, points eliminated per point by a
    Schur complement (3×3 blocks, one 6C×6C reduced system). A weak prior (σ ``sigma_rot`` rad,
    ``sigma_trans`` m) towards the given poses fixes the gauge (a similarity of the whole rig) near
    them. Returns the corrected cameras.
    """
    C = cams.shape[0]
    sel = (inl.sum(0) >= 2) & np.isfinite(X[..., 0])
    if sel.sum() < 10:
        return cams
    P = X[sel].copy()  # (N,3)
    obs = V.xy[:, sel].transpose(1, 0, 2)  # (N,C,2)
    m = inl[:, sel].T  # (N,C)
    w0 = np.where(m, w_obs[:, sel].T, 0.0)
    fxy = V.f[:, 0, 0, :]  # (C,2)
    R = cams[:, 0, :3, :3].copy()
    t = cams[:, 0, :3, 3].copy()
    prior = np.tile(np.r_[np.full(3, 1.0 / sigma_rot ** 2), np.full(3, 1.0 / sigma_trans ** 2)], C)
    xi_tot = np.zeros((C, 6))
    for _ in range(iters):
        d = P[:, None, :] - t[None]  # (N,C,3)
        pc = np.einsum("cji,ncj->nci", R, d)  # Rᵀ (X − t)
        z = pc[..., 2]
        front = z > 1e-3
        iz = 1.0 / np.where(front, z, 1.0)
        x, y = pc[..., 0] * iz, pc[..., 1] * iz
        r = np.stack([(x - np.nan_to_num(obs[..., 0])) * fxy[:, 0], (y - np.nan_to_num(obs[..., 1])) * fxy[:, 1]], -1)
        rn = np.linalg.norm(r, axis=-1)
        w = np.where(front, w0 * np.where(rn <= huber_px, 1.0, huber_px / np.maximum(rn, 1e-12)), 0.0)
        Dpi = np.zeros(pc.shape[:2] + (2, 3))
        Dpi[..., 0, 0], Dpi[..., 0, 2] = fxy[:, 0] * iz, -fxy[:, 0] * x * iz
        Dpi[..., 1, 1], Dpi[..., 1, 2] = fxy[:, 1] * iz, -fxy[:, 1] * y * iz
        JX = Dpi @ R.transpose(0, 2, 1)[None]  # ∂uv/∂X = Dπ Rᵀ
        Jc = np.concatenate([Dpi @ _hat(pc), -Dpi], axis=-1)  # ∂p_c/∂ω = [p_c]×, ∂p_c/∂v = −I
        N = len(P)
        sw = np.sqrt(w)[..., None, None]
        JXw, Jcw = JX * sw, Jc * sw  # whitened rows
        rw = r * sw[..., 0]
        JXf = JXw.reshape(N, 2 * C, 3)
        HXX = JXf.transpose(0, 2, 1) @ JXf + 1e-9 * np.eye(3)
        HcX = Jcw.transpose(0, 1, 3, 2) @ JXw  # (N,C,6,3)
        gX = (JXf.transpose(0, 2, 1) @ rw.reshape(N, 2 * C, 1))[..., 0]
        gc = (Jcw.transpose(0, 1, 3, 2) @ rw[..., None])[..., 0].sum(0) + prior.reshape(C, 6) * xi_tot
        Hinv = np.linalg.inv(HXX)
        M = HcX @ Hinv[:, None]  # (N,C,6,3)
        Mf = M.transpose(1, 2, 0, 3).reshape(6 * C, 3 * N)
        Hf = HcX.transpose(1, 2, 0, 3).reshape(6 * C, 3 * N)
        S = -(Mf @ Hf.T)
        Jcf = Jcw.transpose(1, 0, 2, 3).reshape(C, 2 * N, 6)
        Hcc = Jcf.transpose(0, 2, 1) @ Jcf  # (C,6,6)
        for c in range(C):
            S[6 * c:6 * c + 6, 6 * c:6 * c + 6] += Hcc[c]
        S += np.diag(prior)
        b = gc - (M @ gX[:, None, :, None])[..., 0].sum(0)
        try:
            dc = np.linalg.solve(S, -b.reshape(-1)).reshape(C, 6)
        except np.linalg.LinAlgError:
            break
        dX = -(Hinv @ (gX + (HcX.transpose(0, 1, 3, 2) @ dc[None, :, :, None])[..., 0].sum(1))[..., None])[..., 0]
        P += dX
        t = t + np.einsum("cij,cj->ci", R, dc[:, 3:])
        R = R @ exp_so3(dc[:, :3])
        xi_tot += dc
        if np.abs(dc).max() < 1e-7:
            break
    out = cams.copy()
    out[:, 0, :3, :3], out[:, 0, :3, 3] = R, t
    return out


def _hat(w):
    H = np.zeros(w.shape + (3,))
    H[..., 0, 1], H[..., 0, 2], H[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    H[..., 1, 0], H[..., 2, 0], H[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    return H


def _triangulate_xy(xy, obs, conf, cams, intr, *, threshold_px=15.0, min_views=2, self_calibrate=True,
                    min_angle_deg=2.0, max_spread=1.5, max_jump=0.15, max_pairs=45) -> Triangulation:
    C, T, K = obs.shape
    tau = float(threshold_px)
    if not (np.isfinite(tau) and tau > 0):
        raise InputError(f"threshold_px: expected a positive number of pixels, got {threshold_px}")
    if int(min_views) < 2:
        raise InputError(f"min_views: a point needs at least 2 views, got {min_views}")
    if C < 2:
        raise InputError(f"triangulate: needs at least two cameras, the session has {C}")
    if not (np.isfinite(min_angle_deg) and 0 < min_angle_deg < 90):
        raise InputError(f"min_angle_deg: expected an angle in (0, 90) degrees, got {min_angle_deg}")
    min_ndet = 0.5 * np.sin(np.radians(min_angle_deg)) ** 2
    f = np.array([[k.fx, k.fy] for k in intr])[:, None, None, :]  # (C,1,1,2)
    w_obs = np.where(obs, np.maximum(conf, 1e-3) ** 2, 0.0)  # conf as a proxy of 1/σ
    args = (min_ndet, int(max_pairs), float(max_spread))
    sel_cams = cams
    if self_calibrate and cams.shape[1] == 1 and C >= 3:
        sub = np.unique(np.linspace(0, T - 1, min(T, 100)).round().astype(int))
        xs, os_, ws = xy[:, sub], obs[:, sub], w_obs[:, sub]
        V0 = _Views(xs, os_, cams, f)
        before = int(_ransac(V0, ws, tau, *args)[1].sum())
        X, inl, _, _ = _ransac(V0, ws, 4.0 * tau, *args)
        cc = _consistent_cameras(V0, cams, X, inl, ws)
        inl = _ransac(_Views(xs, os_, cc, f), ws, tau, *args)[1]
        if int(inl.sum()) > before:  # keep the correction only if more detections agree at τ
            sel_cams = cc
    V = _Views(xy, obs, sel_cams, f)
    X, inl, e, z = _ransac(V, w_obs, tau, *args, max_jump=float(max_jump))
    if sel_cams is not cams:  # final points with the given cameras over the selected inliers
        V = _Views(xy, obs, cams, f)
        for _ in range(2):
            Xn, ok = V.refit(w_obs, inl, z, min_ndet)
            X = np.where(ok[..., None], Xn, np.nan)
            e, z = V.reproject(X)
            inl &= ok[None]
    n_inl = inl.sum(axis=0)
    good = (n_inl >= min_views) & np.isfinite(X[..., 0])
    X[~good] = np.nan
    inl &= good[None]
    e2 = np.where(inl, e, 0.0) ** 2
    rms = np.where(good, np.sqrt(e2.sum(0) / np.maximum(n_inl, 1)), np.nan)
    weights = np.where(good, np.where(inl, w_obs, 0.0).sum(axis=0) / 2.0, 0.0)
    return Triangulation(X, inl, obs.sum(axis=0), inl.sum(axis=0), rms, weights, xy)


@_one_blas_thread
def refine_static_cameras(session, w_T_c, intrinsics, *, threshold_px: float = 15.0, max_frames: int = 100,
                          sigma_rot: float = 0.05, sigma_trans: float = 0.2) -> tuple[np.ndarray, dict]:
    """Make static cameras mutually consistent from the 2D keypoints of every person.

    ``w_T_c`` (C,4,4) camera → world (m), C ≥ 3 recommended. Robust triangulation (as
    :func:`triangulate`, on up to ``max_frames`` evenly spaced frames) selects inlier
    observations; a bundle adjustment of the camera poses (points eliminated, Huber, a weak prior
    σ ``sigma_rot`` rad / ``sigma_trans`` m towards the given poses that fixes the gauge near them)
    makes them consistent; inliers are re-selected and the adjustment repeated once. Returns the
    corrected (C,4,4) poses and ``info`` (per-camera rotation change ``rot_change_deg``,
    ``trans_change_m``, median inlier reprojection error before / after, inlier counts).

    On synth static4 (rig 1–2° / 5–10 cm off) the corrected cameras are 0.2–0.9° / 2–7 cm from
    the truth and triangulated keypoints 40–45 mm instead of ≈ 94 mm. Metric scale comes from the
    given poses (the prior), so it is only as good as their baseline.
    """
    from trophies_graph.session import Session

    if not isinstance(session, Session):
        raise InputError(f"session: expected a trophies_graph Session, got {type(session).__name__}")
    C, T, H, K = session.n_cameras, session.n_frames, session.n_people, session.n_keypoints
    cams, intr = _check_cameras(w_T_c, intrinsics, C, T)
    if cams.shape[1] != 1:
        raise InputError("refine_static_cameras: expected static cameras w_T_c (C×4×4)")
    if C < 2:
        raise InputError(f"refine_static_cameras: needs at least two cameras, the session has {C}")
    sub = np.unique(np.linspace(0, T - 1, min(T, int(max_frames))).round().astype(int))
    uv = session.uv[:, sub].reshape(C, len(sub), H * K, 2)  # people side by side as keypoints
    conf = np.asarray(session.conf[:, sub]).reshape(C, len(sub), H * K)
    xy, obs = _undistort_all(uv, ~np.isnan(uv[..., 0]), intr)
    f = np.array([[k.fx, k.fy] for k in intr])[:, None, None, :]
    w = np.where(obs, np.maximum(conf, 1e-3) ** 2, 0.0)
    tau = float(threshold_px)
    args = (0.5 * np.sin(np.radians(2.0)) ** 2, 45, np.inf)  # no body-spread check across people
    V0 = _Views(xy, obs, cams, f)
    X, inl, e, _ = _ransac(V0, w, 4.0 * tau, *args)
    before = float(np.median(e[inl])) if inl.any() else float("nan")
    cc = cams
    for tau_k in (2.0 * tau, tau):
        cc = _consistent_cameras(_Views(xy, obs, cc, f), cc, X, inl, w, sigma_rot=sigma_rot, sigma_trans=sigma_trans)
        X, inl, e, _ = _ransac(_Views(xy, obs, cc, f), w, tau_k, *args)
    dR = np.einsum("cji,cjk->cik", cams[:, 0, :3, :3], cc[:, 0, :3, :3])
    info = {
        "rot_change_deg": np.degrees(np.linalg.norm(log_so3(dR), axis=-1)).tolist(),
        "trans_change_m": np.linalg.norm(cc[:, 0, :3, 3] - cams[:, 0, :3, 3], axis=-1).tolist(),
        "median_reproj_px_before": before,
        "median_reproj_px_after": float(np.median(e[inl])) if inl.any() else float("nan"),
        "inliers": int(inl.sum()), "observations": int(obs.sum()), "frames_used": int(len(sub)),
    }
    return np.ascontiguousarray(cc[:, 0]), info


# ============================================================================ robust LM core


def _robust(s: np.ndarray, kind: str, c: float) -> tuple[np.ndarray, np.ndarray]:
    """ρ(s) and ρ'(s) of squared residual norms s for ``kind`` in ("l2", "huber", "cauchy")."""
    if kind == "l2" or not np.isfinite(c):
        return s, np.ones_like(s)
    c2 = c * c
    if kind == "huber":
        r = np.sqrt(s)
        inside = r <= c
        return np.where(inside, s, 2.0 * c * r - c2), np.where(inside, 1.0, c / np.maximum(r, 1e-300))
    if kind == "cauchy":
        return c2 * np.log1p(s / c2), 1.0 / (1.0 + s / c2)
    raise InputError(f"robust loss: expected 'l2', 'huber' or 'cauchy', got {kind!r}")


def _retract(roots: np.ndarray, theta: np.ndarray, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Right perturbation of the root, R·Exp(ω), t + R v, and θ + δθ (delta = [ω, v, δθ])."""
    out = roots.copy()
    out[:, :3, :3] = roots[:, :3, :3] @ exp_so3(delta[:, :3])
    out[:, :3, 3] = roots[:, :3, 3] + np.einsum("nij,nj->ni", roots[:, :3, :3], delta[:, 3:6])
    return out, theta + delta[:, _N_ROOT:]


#: linearize(roots, theta, beta, jacobians) -> (r (N,G,d), J_x (N,G,d,P) or None, J_β (N,G,d,B) or
#: None, base weights (N,G)); J_x columns: root [ω, v] then the θ entries listed in ``cols``.
Linearize = Callable[[np.ndarray, np.ndarray, np.ndarray, bool], tuple]


def _lm(linearize: Linearize, roots, theta, beta, *, cols, prior_mean, prior_prec, robust, iters: int,
        beta_prec=None, root_prior=None, lam=None, tol: float = 1e-7):
    """Batched Levenberg–Marquardt over N frames (root [ω, v] and θ[cols] each), optionally with
    a shape β shared by all frames (``beta_prec`` not None: β is a variable with prior
    precision ``beta_prec`` (B,), eliminated by a Schur complement of the per-frame blocks).

    Cost: Σ_frames [Σ_g w_g ρ(‖r_g‖²) + Σ_cols p (θ − θ₀)² + (t − t₀)ᵀ Λ (t − t₀)] + Σ β² p_β,
    t the root translation, ``root_prior`` = (t₀ (N,3), Λ (N,3,3)) or None, ρ = ``robust`` (kind,
    scale) with IRLS weights ρ' in the Gauss–Newton matrix; Marquardt damping λ_t·diag per frame
    (accepted ×0.3, rejected ×10) and λ_β on the reduced β system. With β free a step is taken
    when the total cost drops; frames whose own cost rose keep their previous pose.
    Returns (roots, theta, beta, lam (N,), cost (N,), iterations run).
    """
    N, n_th = theta.shape
    cols = np.asarray(cols, dtype=int)
    P = _N_ROOT + len(cols)
    fit_beta = beta_prec is not None
    if lam is None:
        lam = np.full(N, 1e-3)
    lam = lam.copy()
    lam_b = 1e-3
    kind, c = robust
    prior_prec = np.broadcast_to(prior_prec, (N, n_th))
    prior_mean = np.broadcast_to(prior_mean, (N, n_th))
    pp = prior_prec[:, cols]
    dix = np.arange(P)

    def cost_of(r, w, th, b, R_):
        s_ = np.einsum("ngd,ngd->ng", r, r)
        rho, drho = _robust(s_, kind, c)
        dth = th - prior_mean
        cb = float(beta_prec @ (b * b)) if fit_beta else 0.0
        cf = (w * rho).sum(1) + (prior_prec * dth * dth).sum(1)
        if root_prior is not None:
            dt = R_[:, :3, 3] - root_prior[0]
            cf = cf + np.einsum("ni,nij,nj->n", dt, root_prior[1], dt)
        return cf, cb, drho

    r, Jx, Jb, w = linearize(roots, theta, beta, True)
    cf, cb, drho = cost_of(r, w, theta, beta, roots)
    it = 0
    while it < iters:
        it += 1
        d = r.shape[-1]
        Wr = np.repeat(w * drho, d, axis=1)  # (N, G·d)
        rf = r.reshape(N, -1)
        Jf = Jx.reshape(N, -1, P)
        JW = Jf * Wr[..., None]
        A = JW.transpose(0, 2, 1) @ Jf
        g = np.einsum("nmp,nm->np", JW, rf)
        A[:, dix[_N_ROOT:], dix[_N_ROOT:]] += pp
        g[:, _N_ROOT:] += pp * (theta[:, cols] - prior_mean[:, cols])
        if root_prior is not None:  # t(v) = t + R v: ∂t/∂v = R
            Rt = roots[:, :3, :3]
            A[:, 3:6, 3:6] += Rt.transpose(0, 2, 1) @ root_prior[1] @ Rt
            g[:, 3:6] += np.einsum("nji,njk,nk->ni", Rt, root_prior[1], roots[:, :3, 3] - root_prior[0])
        A[:, dix, dix] += lam[:, None] * A[:, dix, dix] + 1e-9
        if fit_beta:
            Jbf = Jb.reshape(N, -1, Jb.shape[-1])
            Cb = JW.transpose(0, 2, 1) @ Jbf  # (N,P,B)
            Y = np.linalg.solve(A, np.concatenate([g[..., None], Cb], axis=-1))
            S = np.einsum("nm,nmb,nmc->bc", Wr, Jbf, Jbf) - np.einsum("npb,npc->bc", Cb, Y[..., 1:])
            S += np.diag(beta_prec)
            S[np.diag_indices_from(S)] *= 1.0 + lam_b
            gb = np.einsum("nm,nmb,nm->b", Wr, Jbf, rf) + beta_prec * beta
            db = np.linalg.solve(S, -(gb - np.einsum("npb,np->b", Cb, Y[..., 0])))
            dx = -(Y[..., 0] + Y[..., 1:] @ db)
        else:
            db = 0.0
            dx = -np.linalg.solve(A, g[..., None])[..., 0]
        delta = np.zeros((N, _N_ROOT + n_th))
        delta[:, :_N_ROOT] = dx[:, :_N_ROOT]
        delta[:, _N_ROOT + cols] = dx[:, _N_ROOT:]
        roots_n, theta_n = _retract(roots, theta, delta)
        beta_n = beta + db
        r_n, _, _, w_n = linearize(roots_n, theta_n, beta_n, False)
        cf_n, cb_n, _ = cost_of(r_n, w_n, theta_n, beta_n, roots_n)
        better = cf_n < cf
        if fit_beta:
            total_ok = cf_n.sum() + cb_n < cf.sum() + cb
            lam_b = max(lam_b * 0.3, 1e-7) if total_ok else min(lam_b * 10.0, 1e7)
            if total_ok:
                beta = beta_n
            acc = better & total_ok
        else:
            total_ok, acc = bool(better.any()), better
        lam = np.where(better, np.maximum(lam * 0.3, 1e-7), np.minimum(lam * 10.0, 1e7))
        rel = np.where(acc, (cf - cf_n) / np.maximum(cf, 1e-300), 0.0)
        roots = np.where(acc[:, None, None], roots_n, roots)
        theta = np.where(acc[:, None], theta_n, theta)
        if total_ok and rel.max() < tol:
            break
        r, Jx, Jb, w = linearize(roots, theta, beta, it < iters)
        cf, cb, drho = cost_of(r, w, theta, beta, roots)
    return roots, theta, beta, lam, cf, it


# ============================================================================ body fit


class BodyFit(NamedTuple):
    """Result of :func:`fit_body` for T frames.

    ``w_T_root`` (T,4,4) canonical root → world; ``theta`` (T,69) rad; ``betas`` (B,);
    ``valid`` (T,) bool frames that had enough points (elsewhere w_T_root and theta are NaN);
    ``residual`` (T,K) ‖fitted − target‖ (m), NaN where the target is missing;
    ``iterations`` total LM iterations run.
    """

    w_T_root: np.ndarray
    theta: np.ndarray
    betas: np.ndarray
    valid: np.ndarray
    residual: np.ndarray
    iterations: int


def _kabsch(src: np.ndarray, dst: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weighted rigid fit dst ≈ R src + t per frame: src (K,3) or (T,K,3), dst (T,K,3), w (T,K).

    Returns R (T,3,3), t (T,3), ok (T,) (≥ 3 weighted points, not collinear).
    """
    ws = w.sum(1)
    safe = np.maximum(ws, 1e-300)[:, None]
    src = np.broadcast_to(src, dst.shape)
    ms = (w[..., None] * src).sum(1) / safe
    md = (w[..., None] * dst).sum(1) / safe
    Hm = np.einsum("tk,tki,tkj->tij", w, src - ms[:, None], dst - md[:, None])
    U, S, Vt = np.linalg.svd(Hm)
    D = np.ones((len(w), 3))
    D[:, 2] = np.sign(np.linalg.det(Vt.transpose(0, 2, 1) @ U.transpose(0, 2, 1)))
    D[D[:, 2] == 0, 2] = 1.0
    Rm = Vt.transpose(0, 2, 1) @ (D[..., None] * U.transpose(0, 2, 1))
    t = md - np.einsum("tij,tj->ti", Rm, ms)
    ok = ((w > 0).sum(1) >= 3) & (S[:, 1] > 1e-6 * np.maximum(S[:, 0], 1e-300))
    return Rm, t, ok


def _swing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Axis-angle (N,3) of the minimal rotation taking direction a to direction b (N,3)."""
    a = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-12)
    b = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-12)
    ax = np.cross(a, b)
    s = np.linalg.norm(ax, axis=-1)
    c = (a * b).sum(-1)
    ang = np.arctan2(s, c)
    out = ax * (ang / np.maximum(s, 1e-12))[..., None]
    out[(s < 1e-9)] = 0.0  # parallel (nothing to do) or antiparallel (axis undefined)
    return out


class _Skeleton:
    """Model tables the IK needs for one (model, layout): joint keypoints and torso keypoints."""

    def __init__(self, model: BodyModel, layout: str):
        kmap = model.keypoints(layout)
        self.K = kmap.n_keypoints
        J = model.n_joints
        self.parents = np.asarray(model.parents)
        # keypoint sitting (almost) on a joint: one rigid attachment with a small offset
        counts = np.bincount(kmap.kp, minlength=self.K)
        self.kp_of_joint = np.full(J, -1)
        best = np.full(J, np.inf)
        for a in range(len(kmap.kp)):
            k, j = kmap.kp[a], kmap.joint[a]
            off = float(np.linalg.norm(kmap.offset0[a]))
            if counts[k] == 1 and off <= 0.03 and off < best[j]:
                best[j], self.kp_of_joint[j] = off, k
        torso = {model.joint_names.index(n) for n in TORSO_JOINTS if n in model.joint_names}
        per_kp = [set() for _ in range(self.K)]
        for a in range(len(kmap.kp)):
            per_kp[kmap.kp[a]].add(int(kmap.joint[a]))
        self.torso_kp = np.array([k for k in range(self.K) if per_kp[k] and per_kp[k] <= torso], dtype=int)
        children = [[c for c in range(J) if self.parents[c] == j] for j in range(J)]
        # joints to swing-initialise: one child, and that child has a joint keypoint
        self.swing = [(j, children[j][0]) for j in range(1, J)
                      if len(children[j]) == 1 and self.kp_of_joint[children[j][0]] >= 0]


def _rest_keypoints(model, layout, betas) -> np.ndarray:
    kern = prepare_body(model, layout, betas)
    return kern.forward_kinematics(np.eye(4)[None], np.zeros((1, kern.n_theta))).points[0]


def _init_pose(model, layout, betas, sk: _Skeleton, y, w, theta0):
    """Root by Kabsch of the torso keypoints (all keypoints if that fails), limbs by swing,
    other joints at ``theta0`` (N,69).

    y (N,K,3), w (N,K). Returns roots (N,4,4), theta (N,69), ok (N,).
    """
    N = len(y)
    rest = _rest_keypoints(model, layout, betas)
    Rm, t, ok = _kabsch(rest[sk.torso_kp], y[:, sk.torso_kp], w[:, sk.torso_kp]) if len(sk.torso_kp) else (
        None, None, np.zeros(N, bool))
    if not ok.all():
        Ra, ta, oka = _kabsch(rest, y, w)
        use = ~ok & oka
        if Rm is None:
            Rm, t = Ra, ta
        else:
            Rm[use], t[use] = Ra[use], ta[use]
        ok = ok | oka
    roots = np.tile(np.eye(4), (N, 1, 1))
    roots[:, :3, :3] = np.where(ok[:, None, None], Rm, np.eye(3))
    roots[:, :3, 3] = np.where(ok[:, None], t, 0.0)
    kern = prepare_body(model, layout, betas)
    theta = np.array(theta0, dtype=np.float64)
    # limbs: walk the tree in order, aligning each rest bone with the observed one
    J = len(sk.parents)
    rel = kern.rel
    Rw = np.empty((N, J, 3, 3))
    cw = np.empty((N, J, 3))
    Rw[:, 0], cw[:, 0] = roots[:, :3, :3], roots[:, :3, 3]
    swing = dict(sk.swing)
    for j in range(1, J):
        p = sk.parents[j]
        cw[:, j] = cw[:, p] + np.einsum("nij,j->ni", Rw[:, p], rel[j])
        o = 3 * (j - 1)
        if j in swing:
            c = swing[j]
            kc = sk.kp_of_joint[c]
            seen = (w[:, kc] > 0) & ok
            target = np.einsum("nji,nj->ni", Rw[:, p], y[:, kc] - cw[:, j])  # in the rest-aligned frame
            th = _swing(np.broadcast_to(rel[c], target.shape), target)
            theta[seen, o:o + 3] = th[seen]
        Rw[:, j] = Rw[:, p] @ exp_so3(theta[:, o:o + 3])
    return roots, theta, ok


def theta_observed(model: BodyModel, layout: str, weights, min_lever: float = 0.05) -> np.ndarray:
    """(T, 3(J−1)) bool: θ entries that move some keypoint with weight > 0 in that frame
    (``weights`` (T,K)) by at least ``min_lever`` m/rad (a keypoint a few cm from its joint, like
    COCO's hips, does not fix the joint's rotation); the others are fixed by priors alone."""
    kern = prepare_body(model, layout, np.zeros(model.n_betas))
    th = np.random.default_rng(0).normal(0.0, 0.3, (1, kern.n_theta))
    fk = kern.forward_kinematics(np.eye(4)[None], th, jacobians=True)
    dep = (np.linalg.norm(fk.d_theta[0], axis=1) > min_lever).astype(np.float64)  # (K, 69)
    return (np.asarray(weights) > 0).astype(np.float64) @ dep > 0


@_one_blas_thread
def fit_body(model: BodyModel, points, layout: str = "joints", weights=None, *, betas=None,
             fit_betas: bool = True, sigma_point: float = 0.02, sigma_theta=None, theta_mean=None,
             sigma_beta: float = 1.0, robust_scale: float = 0.05, rounds: int = 3,
             iterations: Sequence[int] = (3, 2, 2), min_points: int = 6) -> BodyFit:
    """Inverse kinematics of ``model`` to world keypoints ``points`` (T,K,3) m of ``layout``.

    ``weights`` (T,K) ≥ 0 (default 1; NaN points get 0). Cost per frame:
    Σ_k (w_k/σ_p²) ρ(‖p_k(x) − y_k‖²) + Σ ((θ − θ̄)/σ_θ)², plus ‖β‖²/σ_β² once for all frames;
    σ_p = ``sigma_point`` (m); σ_θ = ``sigma_theta`` (rad; scalar, (69,) or (T,69); default
    :func:`theta_prior_sigma`: anatomical ranges for the unobservable spine / neck / collars, 1 rad
    elsewhere), θ̄ = ``theta_mean`` ((T,69), default 0); σ_β = ``sigma_beta``.

    Initialisation: root by weighted Kabsch of the torso keypoints against the rest pose, limbs by
    swinging each rest bone onto its observed direction (other joints start at θ̄). Then
    ``rounds`` robust stages (Huber at 4·``robust_scale``, Cauchy at 2× and 1× ``robust_scale``
    m) of batched Levenberg–Marquardt, ``iterations[r]`` each, over all frames at once: per frame
    a root [ω, v] + θ system, β shared and eliminated by a Schur complement (``fit_betas``;
    ``betas`` (B,) is the start, default 0). Frames with fewer than ``min_points`` weighted points
    are not fitted (``valid`` False, NaN pose).
    """
    if not isinstance(model, BodyModel):
        raise InputError(f"body model: expected a BodyModel, got {type(model).__name__}")
    kmap = model.keypoints(layout)
    K = kmap.n_keypoints
    y = check_array(points, f"target keypoints points (T×{K}×3, layout {layout!r})", (None, K, 3), finite=False)
    T = len(y)
    if T == 0:
        raise InputError("points: no frames")
    if weights is None:
        w = np.ones((T, K))
    else:
        w = check_array(weights, f"keypoint weights (T×K = {T}×{K})", (T, K)).copy()
        if (w < 0).any():
            raise InputError("keypoint weights: must be ≥ 0")
    finite = np.isfinite(y).all(-1)
    w = np.where(finite, w, 0.0)
    y = np.where(finite[..., None], y, 0.0)
    B = model.n_betas
    beta = np.zeros(B) if betas is None else model.check_betas(betas).copy()
    for name, v in (("sigma_point", sigma_point), ("sigma_beta", sigma_beta), ("robust_scale", robust_scale)):
        if not (np.isfinite(v) and v > 0):
            raise InputError(f"{name}: expected a positive number, got {v}")
    n_th = 3 * (model.n_joints - 1)
    if sigma_theta is None:
        sig_th = theta_prior_sigma(model)
    elif np.ndim(sigma_theta) == 0:
        sig_th = np.full(n_th, float(sigma_theta))
    else:
        sig_th = np.asarray(sigma_theta, dtype=np.float64)
        sig_th = check_array(sig_th, f"sigma_theta ({n_th},) or (T×{n_th} = {T}×{n_th})",
                             (n_th,) if sig_th.ndim == 1 else (T, n_th))
    sig_th = np.broadcast_to(sig_th, (T, n_th))
    if not (sig_th > 0).all():
        raise InputError("sigma_theta: every prior sigma must be positive")
    th_mean = np.zeros((T, n_th)) if theta_mean is None else check_array(
        theta_mean, f"theta_mean (T×{n_th} = {T}×{n_th})", (T, n_th))
    iters = list(iterations) + [iterations[-1]] * max(0, rounds - len(iterations))
    sk = _Skeleton(model, layout)
    valid = (w > 0).sum(1) >= max(int(min_points), 3)
    out_roots = np.full((T, 4, 4), np.nan)
    out_theta = np.full((T, 3 * (model.n_joints - 1)), np.nan)
    resid = np.full((T, K), np.nan)
    if not valid.any():
        return BodyFit(out_roots, out_theta, beta, valid, resid, 0)
    idx = np.flatnonzero(valid)
    yv, wv = y[idx], w[idx]
    roots, theta, ok = _init_pose(model, layout, beta, sk, yv, wv, th_mean[idx])
    valid[idx[~ok]] = False
    keep = ok
    idx, yv, wv, roots, theta = idx[keep], yv[keep], wv[keep], roots[keep], theta[keep]
    pm, pprec = th_mean[idx], 1.0 / sig_th[idx] ** 2
    if len(idx) == 0:
        return BodyFit(out_roots, out_theta, beta, valid, resid, 0)
    base = wv / sigma_point ** 2
    cols = active_theta(model, layout)
    beta_prec = np.full(B, 1.0 / sigma_beta ** 2) if (fit_betas and B) else None
    schedule = [("huber", 4.0 * robust_scale), ("cauchy", 2.0 * robust_scale), ("cauchy", robust_scale)]
    if rounds == 1:
        schedule = [("cauchy", robust_scale)]

    ci = _col_index(cols)
    Jbuf = np.empty(yv.shape + (_N_ROOT + len(cols),))

    def linearize(R_, th_, b_, jac):
        fk = prepare_body(model, layout, b_).forward_kinematics(R_, th_, jacobians=jac)
        r = fk.points - yv
        if not jac:
            return r, None, None, base
        Jbuf[..., :_N_ROOT] = fk.d_root
        Jbuf[..., _N_ROOT:] = fk.d_theta[..., ci]
        return r, Jbuf, fk.d_beta, base

    total = 0
    lam = None
    for rnd in range(rounds):
        robust = schedule[min(rnd, len(schedule) - 1)]
        roots, theta, beta, lam, _, n = _lm(linearize, roots, theta, beta, cols=cols, prior_mean=pm,
                                            prior_prec=pprec, robust=robust,
                                            iters=iters[rnd], beta_prec=beta_prec, lam=lam)
        total += n
    kern = prepare_body(model, layout, beta)
    fk = kern.forward_kinematics(roots, theta)
    rv = np.linalg.norm(fk.points - yv, axis=-1)
    resid[idx] = np.where(wv > 0, rv, np.nan)
    out_roots[idx], out_theta[idx] = roots, theta
    return BodyFit(out_roots, out_theta, beta, valid, resid, total)


# ============================================================================ gap filling


def _slerp_fill(roots: np.ndarray, theta: np.ndarray, good: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fill frames where ``good`` is False: slerp / linear interpolation of the root and linear θ
    between the neighbouring good frames, the nearest good frame held before the first / after
    the last one. Returns roots, theta, kind (T,) int: 0 good, 1 interpolated, 2 held."""
    T = len(good)
    gi = np.flatnonzero(good)
    kind = np.zeros(T, int)
    if len(gi) == 0 or good.all():
        return roots, theta, kind
    roots, theta = roots.copy(), theta.copy()
    t = np.arange(T)
    nxt = np.searchsorted(gi, t)  # first good index ≥ t
    bad = ~good
    before = bad & (nxt == 0)
    after = bad & (nxt == len(gi))
    mid = bad & ~before & ~after
    roots[before], theta[before] = roots[gi[0]], theta[gi[0]]
    roots[after], theta[after] = roots[gi[-1]], theta[gi[-1]]
    kind[before | after] = 2
    if mid.any():
        tm = t[mid]
        a = gi[nxt[mid] - 1]
        b = gi[nxt[mid]]
        s = (tm - a) / (b - a)
        Ra, Rb = roots[a, :3, :3], roots[b, :3, :3]
        dR = log_so3(Ra.transpose(0, 2, 1) @ Rb)
        roots[tm, :3, :3] = Ra @ exp_so3(s[:, None] * dR)
        roots[tm, :3, 3] = (1 - s)[:, None] * roots[a, :3, 3] + s[:, None] * roots[b, :3, 3]
        roots[tm, 3] = (0.0, 0.0, 0.0, 1.0)
        theta[tm] = (1 - s)[:, None] * theta[a] + s[:, None] * theta[b]
        kind[mid] = 1
    return roots, theta, kind


def _refine_single_view(model, layout, betas, roots, theta, theta_prec, root_prec, cam_R, cam_t, f, xy, conf,
                        iters: int = 6, robust_px: float = 10.0, sigma_px: float = 3.0):
    """MAP refinement of root and θ of N frames against one view each (2D keypoints), β fixed.

    cam_R (N,3,3), cam_t (N,3) that view's w_T_c; f (N,2) focal lengths (px); xy (N,K,2)
    undistorted normalised observations (NaN missing), conf (N,K). Priors towards the start:
    θ with per-component precision ``theta_prec`` (N,69) (rad⁻²), the root translation with
    precision matrix ``root_prec`` (N,3,3) (m⁻², world frame; a single view fixes depth only
    through the body's size). Cost: Σ conf/σ² ρ(e²), e the reprojection error (px), Cauchy at
    ``robust_px``.
    """
    kern = prepare_body(model, layout, betas)
    seen = np.isfinite(xy).all(-1)
    obs = np.where(seen[..., None], xy, 0.0)
    base0 = np.where(seen, conf, 0.0) / sigma_px ** 2
    Rc = cam_R[:, None]
    tc = cam_t[:, None]
    fx, fy = f[:, None, 0], f[:, None, 1]

    cols = active_theta(model, layout)

    def linearize(R_, th_, b_, jac):
        fk = kern.forward_kinematics(R_, th_, jacobians=jac)
        xc, yc, zc = _to_camera(fk.points, Rc, tc)
        front = zc > 0.1
        iz = 1.0 / np.where(front, zc, 1.0)
        u, v = xc * iz, yc * iz
        r = np.stack([(u - obs[..., 0]) * fx, (v - obs[..., 1]) * fy], axis=-1)
        r = np.where(front[..., None], r, 0.0)
        base = np.where(front, base0, 0.0)
        if not jac:
            return r, None, None, base
        # ∂(u,v)/∂p_w = f·[[1/z, 0, −u/z], [0, 1/z, −v/z]]·Rᵀ
        Dp = np.zeros(fk.points.shape[:2] + (2, 3))
        Dp[..., 0, 0] = iz
        Dp[..., 0, 2] = -u * iz
        Dp[..., 1, 1] = iz
        Dp[..., 1, 2] = -v * iz
        Dp[..., 0, :] *= fx[..., None]
        Dp[..., 1, :] *= fy[..., None]
        Dw = Dp @ Rc.transpose(0, 1, 3, 2)
        Jm = Dw @ np.concatenate([fk.d_root, fk.d_theta[..., _col_index(cols)]], axis=-1)
        return r, Jm, None, base

    out = _lm(linearize, roots, theta, betas, cols=cols, prior_mean=theta.copy(), prior_prec=theta_prec,
              robust=("cauchy", robust_px), iters=iters, root_prior=(roots[:, :3, 3].copy(), root_prec))
    return out[0], out[1]


# ============================================================================ entry point


@dataclass
class InitResult:
    """Initial body of one person over all T frames (world frame, metres, radians).

    - ``w_T_root`` (T,4,4), ``theta`` (T,69), ``betas`` (B,): the initial values (never NaN);
    - ``points`` (T,K,3) triangulated keypoints (NaN where none), ``point_weights`` (T,K),
      ``inliers`` (C,T,K) observations consistent with the triangulation;
    - ``source`` (T,) per-frame label: "triangulated" (IK fit to triangulated keypoints),
      "body_init" (the session's per-view body estimate, refined against that view's keypoints
      when it has enough), "interpolated" (between good frames), "none" (no information: the
      nearest good frame held, before the first or after the last good frame);
    - ``view`` (T,) camera index the body_init frames came from (−1 elsewhere);
    - ``refined`` (T,) bool: body_init / interpolated frames refined against one view's 2D
      keypoints (root and θ, β fixed);
    - ``w_T_c``: the cameras the bodies were fitted in, (C,4,4) or (T,C,4,4) — the given ones,
      or the consistent ones with ``refine_cameras=True``;
    - ``summary``: counts per source, triangulation and fit statistics, timings (s), and with
      ``refine_cameras`` the camera corrections (``cameras_refined``).
    """

    person_id: str
    w_T_root: np.ndarray
    theta: np.ndarray
    betas: np.ndarray
    points: np.ndarray
    point_weights: np.ndarray
    inliers: np.ndarray
    source: np.ndarray
    view: np.ndarray
    refined: np.ndarray
    w_T_c: np.ndarray
    summary: dict = field(default_factory=dict)

    @property
    def present(self) -> np.ndarray:
        """(T,) bool: frames with some measurement behind the value (source ≠ "none")."""
        return self.source != "none"


def _best_views(session, h, body_init):
    """Per frame the most confident per-view body estimate of person h: (T,) camera or −1.

    Confidence = Σ of that view's keypoint confidences for the person, ties broken by the
    smaller stated translation sigma."""
    present = body_init.present[:, :, h]  # (C,T)
    score = np.where(present, session.conf[:, :, h].sum(-1), -np.inf)
    sig = np.where(present, np.linalg.norm(np.nan_to_num(body_init.trans_sigma[:, :, h], nan=np.inf), axis=-1), np.inf)
    best = np.argmax(score - 1e-6 * np.minimum(sig, 1e6), axis=0)
    best[~present.any(0)] = -1
    return best


def _gaps(good: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For every frame: length of the run of non-good frames it lies in (0 for good frames) and
    whether that run is bounded by good frames on both sides."""
    T = len(good)
    gi = np.flatnonzero(good)
    t = np.arange(T)
    if len(gi) == 0:
        return np.where(good, 0, T), np.zeros(T, bool)
    nxt = np.searchsorted(gi, t)
    prev = np.where(nxt > 0, gi[np.maximum(nxt - 1, 0)], -1)
    prev = np.where(good, t, prev)
    nx = np.where(nxt < len(gi), gi[np.minimum(nxt, len(gi) - 1)], T)
    length = np.where(good, 0, nx - prev - 1)
    bounded = ~good & (prev >= 0) & (nx < T)
    return length, bounded


def _distance_to(good: np.ndarray) -> np.ndarray:
    """(T,) number of frames to the nearest frame where ``good`` (inf if none)."""
    gi = np.flatnonzero(good)
    t = np.arange(len(good))
    if len(gi) == 0:
        return np.full(len(good), np.inf)
    n = np.searchsorted(gi, t)
    d_next = np.where(n < len(gi), gi[np.minimum(n, len(gi) - 1)] - t, np.inf)
    d_prev = np.where(n > 0, t - gi[np.maximum(n - 1, 0)], np.inf)
    return np.minimum(d_next, d_prev)


def _median_residual(res: np.ndarray) -> np.ndarray:
    """Per-frame median of the finite entries of res (T,K); inf for a frame without any."""
    med = _masked_median(res, np.isfinite(res))
    return np.where(np.isfinite(med), med, np.inf)


@_one_blas_thread
def initialize_people(session, model: BodyModel, w_T_c=None, intrinsics=None, *, pose_source: str = "rig",
                      threshold_px: float = 15.0, min_points: int = 6, max_residual: float = 0.08,
                      refine_min_keypoints: int = 8, max_interp_gap: int = 30, fill_weight: float = 0.3,
                      interp_sigma: tuple[float, float] = (0.02, 0.015), refine_cameras: bool = False,
                      fit_options: dict | None = None) -> list[InitResult]:
    """Initial w_T_root, θ, β of every person of ``session`` for the batch solver.

    ``w_T_c`` (C,4,4) static or (T,C,4,4) moving cameras (camera → world, metres); None takes
    the session's ``pose_source`` poses (:func:`camera_poses`). ``intrinsics``: C
    :class:`Intrinsics` (None: the session's). Per person:

    1. :func:`triangulate` (``threshold_px``) and :func:`fit_body` (``fit_options`` passed on);
       a keypoint missing in a frame with ≥ ``min_points`` triangulated keypoints, but triangulated
       in ≥ 2 of frames t±1, t±2, enters the fit as their median with weight ``fill_weight``
       (0 disables; ≈ ⅓ of a two-view point). A frame
       is "triangulated" with ≥ ``min_points`` points and a median fit residual ≤
       ``max_residual`` m. θ entries no observed keypoint constrains (:func:`theta_observed`, e.g.
       legs never in view) take the per-view estimate's θ as prior mean.
    2. Other frames take the most confident per-view body estimate (``session.body_init``,
       mapped to the world by that view's ``w_T_c``) — except frames where no view has
       ≥ ``refine_min_keypoints`` detections *and* that lie in a gap of at most
       ``max_interp_gap`` frames between triangulated frames: a regressor's root depth
       (≈ 10 % of the distance) is worse there than interpolation (measured on static4, a
       10-frame gap: 417 mm vs 43 mm MPJPE), so they are interpolated. Inside a gap the
       body_init root translation is fused (inverse variance) with the interpolated one: its
       stated camera-frame ``trans_sigma`` against σ_int = ``interp_sigma[0]`` +
       ``interp_sigma[1]``·(frames to the nearest triangulated frame) (m).
    3. The remaining frames are interpolated (slerp / linear root, linear θ) between the frames
       of 1–2, or hold the nearest one before the first / after the last ("none").
    4. body_init and interpolated frames with ≥ ``refine_min_keypoints`` detections in one view
       are refined against that view's 2D keypoints (root and θ, β fixed; ``refined``): a MAP
       estimate with the root-translation prior of 2 (a single view fixes depth only through the
       body's size) and a θ prior (body_init's ``theta_sigma``, else 0.5 rad).

    ``refine_cameras`` (static cameras): first make the cameras consistent with
    :func:`refine_static_cameras` and initialise the bodies in those cameras (returned as
    ``InitResult.w_T_c``); otherwise the bodies fit the given cameras (default).

    Raises :class:`InputError` for bad shapes, and naming the person when it can be initialised in
    no frame at all (never triangulated — fewer than two cameras see it consistently — and no
    per-view body estimate). Documented fallback: a person never triangulated (or a one-camera
    session) but with per-view estimates is initialised from body_init alone, β the median of the
    per-view estimates if they belong to this model (else 0); ``summary["frames"]`` shows it.
    """
    from trophies_graph.session import Session

    if not isinstance(session, Session):
        raise InputError(f"session: expected a trophies_graph Session, got {type(session).__name__}")
    if not isinstance(model, BodyModel):
        raise InputError(f"body model: expected a BodyModel, got {type(model).__name__}")
    C, T, K = session.n_cameras, session.n_frames, session.n_keypoints
    if w_T_c is None:
        w_T_c = camera_poses(session, pose_source)
    if intrinsics is None:
        intrinsics = [c.intrinsics for c in session.cameras]
    cams, intr = _check_cameras(w_T_c, intrinsics, C, T)
    cam_info = None
    if refine_cameras:
        if cams.shape[1] != 1:
            raise InputError("refine_cameras: only static cameras (C×4×4) can be refined here")
        refined_cams, cam_info = refine_static_cameras(session, cams[:, 0], intr, threshold_px=threshold_px)
        cams = refined_cams[:, None]
    cams_out = cams[:, 0].copy() if cams.shape[1] == 1 else cams.transpose(1, 0, 2, 3).copy()
    layout = session.layout
    kmap = model.keypoints(layout)
    if kmap.n_keypoints != K:
        raise InputError(f"session has {K} keypoints per person but layout {layout!r} on model "
                         f"{model.name!r} has {kmap.n_keypoints}")
    opts = dict(fit_options or {})
    opts.setdefault("min_points", min_points)
    cams_t = np.broadcast_to(cams, (C, T, 4, 4))
    f_all = np.array([[k.fx, k.fy] for k in intr])
    body_init = session.body_init
    n_th = 3 * (model.n_joints - 1)
    results = []
    for h, pid in enumerate(session.people):
        t0 = time.perf_counter()
        uv = session.uv[:, :, h]
        conf = np.asarray(session.conf[:, :, h])
        xy, obs = _undistort_all(uv, ~np.isnan(uv[..., 0]), intr)
        if C >= 2:
            tri = _triangulate_xy(xy, obs, conf, cams, intr, threshold_px=threshold_px)
        else:  # one camera: nothing to triangulate, body_init and interpolation only
            tri = Triangulation(np.full((T, K, 3), np.nan), np.zeros((C, T, K), bool), obs.sum(0),
                                np.zeros((T, K), int), np.full((T, K), np.nan), np.zeros((T, K)), xy)
        t1 = time.perf_counter()
        best = _best_views(session, h, body_init) if body_init is not None else np.full(T, -1)
        fopts = dict(opts)
        if best.max() >= 0 and "sigma_theta" not in fopts and "theta_mean" not in fopts:
            # θ that no observed keypoint constrains: the per-view regressor's θ as prior mean
            free = ~theta_observed(model, layout, tri.weights) & (best >= 0)[:, None]  # before filling
            tb = np.maximum(best, 0)
            th_bi = np.nan_to_num(body_init.theta[tb, np.arange(T), h])
            sig_bi = np.nan_to_num(body_init.theta_sigma[tb, np.arange(T), h], nan=1.0)
            fopts["theta_mean"] = np.where(free, th_bi, 0.0)
            fopts["sigma_theta"] = np.where(free, np.maximum(sig_bi, 0.1)[:, None], theta_prior_sigma(model)[None])
        # a keypoint missing in a frame but present around it: the temporal median, at low weight
        pts, wts = tri.points, tri.weights
        if fill_weight > 0 and T > 2:
            ref = _temporal_reference(tri.points)
            real = np.isfinite(tri.points[..., 0])
            miss = ~real & np.isfinite(ref[..., 0]) & (real.sum(1) >= fopts["min_points"])[:, None]
            pts = np.where(miss[..., None], ref, tri.points)
            wts = np.where(miss, fill_weight, tri.weights)
        fit = fit_body(model, pts, layout, wts, **fopts)
        t2 = time.perf_counter()
        good = fit.valid & (_median_residual(fit.residual) <= max_residual)
        roots = np.where(good[:, None, None], fit.w_T_root, 0.0)
        theta = np.where(good[:, None], fit.theta, 0.0)
        source = np.full(T, "none", dtype="<U12")
        source[good] = "triangulated"
        view = np.full(T, -1)
        betas = fit.betas
        n_det = obs.sum(-1)  # (C,T) detections per view
        supported = n_det.max(0) >= refine_min_keypoints
        # ---- interpolation over triangulated frames: a root-translation prior elsewhere
        eye = np.eye(3)
        t_int = None
        if good.any():
            r_int, _, _ = _slerp_fill(roots, theta, good)
            t_int = r_int[:, :3, 3]
            L_int = eye / (interp_sigma[0] + interp_sigma[1] * _distance_to(good))[:, None, None] ** 2
        # ---- per-view body estimates where not triangulated
        use_bi = np.zeros(T, bool)
        L_prior = np.zeros((T, 3, 3))
        if body_init is not None:
            gap_len, bounded = _gaps(good)
            short = bounded & (gap_len <= max_interp_gap)
            use_bi = ~good & (best >= 0) & (supported | ~short)
            if not good.any() and use_bi.any():
                if body_init.model == model.name and body_init.betas.shape[-1] == model.n_betas:
                    bb = body_init.betas[:, :, h][body_init.present[:, :, h]]
                    betas = np.median(bb, axis=0)
                else:
                    betas = np.zeros(model.n_betas)
            if use_bi.any():
                tb = np.flatnonzero(use_bi)
                cb = best[tb]
                rb = cams_t[cb, tb] @ body_init.c_T_root[cb, tb, h]
                U, _, Vt = np.linalg.svd(rb[:, :3, :3])  # re-orthonormalise the product
                rb[:, :3, :3] = U @ Vt
                # stated camera-frame translation sigmas → world precision; fuse with interpolation
                Rc = cams_t[cb, tb, :3, :3]
                sig = np.maximum(body_init.trans_sigma[cb, tb, h], 1e-3)
                L_bi = Rc @ (np.eye(3) / sig[:, None, :] ** 2) @ Rc.transpose(0, 2, 1)
                if t_int is not None:
                    L = L_bi + L_int[tb]
                    rhs = L_bi @ rb[:, :3, 3, None] + L_int[tb] @ t_int[tb, :, None]
                    rb[:, :3, 3] = np.linalg.solve(L, rhs)[..., 0]
                    L_bi = L
                L_prior[tb] = L_bi
                roots[tb] = rb
                th = body_init.theta[cb, tb, h]
                theta[tb] = th if th.shape[-1] == n_th else 0.0
                source[tb] = "body_init"
                view[tb] = cb
        anchors = good | use_bi
        if not anchors.any():
            raise InputError(
                f"person {pid!r}: cannot be initialised — never seen by two cameras with enough "
                f"consistent keypoints (at most {int(tri.n_inliers.max(initial=0))} agreeing views per "
                f"keypoint, no frame with {min_points} triangulated keypoints) and no per-view body "
                "estimate (session.body_init)")
        # ---- interpolate the rest over time
        roots, theta, kind = _slerp_fill(roots, theta, anchors)
        source[kind == 1] = "interpolated"
        source[kind == 2] = "none"
        rest = kind > 0
        L_prior[rest] = eye / (interp_sigma[0] + interp_sigma[1] * _distance_to(anchors)[rest])[:, None, None] ** 2
        # ---- refine single-view frames against their 2D keypoints (MAP with the priors above)
        refined = np.zeros(T, bool)
        cand = ((source == "body_init") | (source == "interpolated")) & supported
        if cand.any():
            tr = np.flatnonzero(cand)
            most = np.argmax(n_det[:, tr], axis=0)
            cv = np.where((view[tr] >= 0) & (n_det[np.maximum(view[tr], 0), tr] >= refine_min_keypoints),
                          view[tr], most)
            ths = np.full(len(tr), 0.5)
            if body_init is not None:
                sig = body_init.theta_sigma[cv, tr, h]
                ths = np.where((source[tr] == "body_init") & np.isfinite(sig), sig, ths)
            prec = np.broadcast_to((1.0 / np.maximum(ths, 1e-3) ** 2)[:, None], (len(tr), n_th))
            r_new, th_new = _refine_single_view(
                model, layout, betas, roots[tr], theta[tr], prec, L_prior[tr], cams_t[cv, tr, :3, :3],
                cams_t[cv, tr, :3, 3], f_all[cv], xy[cv, tr], conf[cv, tr])
            roots[tr], theta[tr] = r_new, th_new
            refined[tr] = True
        t3 = time.perf_counter()
        n_obs = int(obs.sum())
        fin_r = np.isfinite(tri.reproj_px)
        fin_f = np.isfinite(fit.residual)
        summary = {
            "frames": {src: int((source == src).sum()) for src in SOURCES},
            "n_frames": T,
            "points_triangulated": int(np.isfinite(tri.points[..., 0]).sum()),
            "points_observed_2views": int((tri.n_views >= 2).sum()),
            "inlier_fraction": float(tri.inliers.sum() / max(n_obs, 1)),
            "median_reproj_px": float(np.median(tri.reproj_px[fin_r])) if fin_r.any() else float("nan"),
            "median_fit_residual_m": float(np.median(fit.residual[fin_f])) if fin_f.any() else float("nan"),
            "fit_iterations": int(fit.iterations),
            "single_view_refined": int(refined.sum()),
            "time_s": {"triangulate": t1 - t0, "fit": t2 - t1, "fill": t3 - t2, "total": t3 - t0},
            "cameras_refined": cam_info,
        }
        results.append(InitResult(pid, roots, theta, np.asarray(betas, dtype=np.float64), tri.points, tri.weights,
                                  tri.inliers, source, view, refined, cams_out, summary))
    return results


__all__ = ["BodyFit", "InitResult", "SOURCES", "THETA_PRIOR_SIGMA", "TORSO_JOINTS", "Triangulation", "camera_poses",
           "fit_body", "initialize_people", "refine_static_cameras", "theta_observed", "theta_prior_sigma",
           "triangulate"]
