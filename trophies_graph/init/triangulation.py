"""Robust multi-view triangulation of a person's keypoints, and static cameras made consistent.

Cameras are given (metric ``w_T_c``, camera → world, OpenCV axes; static (C,4,4) or moving
(T,C,4,4)) with their :class:`~trophies_graph.camera.Intrinsics`. :func:`triangulate`: every
keypoint in every frame from all cameras at once — every pair of views proposes a point
(least-squares ray intersection on undistorted normalised coordinates), the proposal with the best
truncated reprojection score (MSAC, threshold in pixels) wins among those that are plausible (near
the body, near the same keypoint in the neighbouring frames), then confidence- and depth-weighted
refits over its inliers. Inliers are selected with cameras made mutually consistent by a small
per-camera correction, so that a rig calibration a degree off does not turn good detections into
outliers (:func:`refine_static_cameras` returns those corrections). Vectorised over frames ×
keypoints × pairs in numpy. World z up, metres, pixels.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np

from trophies_graph.errors import InputError
from trophies_graph.geometry import exp_so3, hat, log_so3
from trophies_graph.init.common import check_cameras, one_blas_thread, person_index, to_camera, undistort_observations
from trophies_graph.session import Session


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


@one_blas_thread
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
    if not isinstance(session, Session):
        raise InputError(f"session: expected a trophies_graph Session, got {type(session).__name__}")
    h = person_index(session, person)
    C, T = session.n_cameras, session.n_frames
    cams, intr = check_cameras(w_T_c, intrinsics, C, T)
    uv = session.uv[:, :, h]
    conf = np.asarray(session.conf[:, :, h], dtype=np.float64)
    xy, obs = undistort_observations(uv, ~np.isnan(uv[..., 0]), intr)
    return triangulate_observations(xy, obs, conf, cams, intr, threshold_px=threshold_px, min_views=min_views,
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
        xc, yc, zc = to_camera(X[..., None, :, :, :], self.R, self.ctr)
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


def masked_median(v: np.ndarray, mask: np.ndarray) -> np.ndarray:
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
    return masked_median(X, use)


def temporal_reference(X: np.ndarray, half: int = 2) -> np.ndarray:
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
        ref = temporal_reference(np.where(have[..., None], Xb, np.nan))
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
        Jc = np.concatenate([Dpi @ hat(pc), -Dpi], axis=-1)  # ∂p_c/∂ω = [p_c]×, ∂p_c/∂v = −I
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


def triangulate_observations(xy, obs, conf, cams, intr, *, threshold_px=15.0, min_views=2, self_calibrate=True,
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


@one_blas_thread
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

    What it buys on a rig a degree or two off is in docs/DECISIONS.md. Metric scale comes from
    the given poses (the prior), so it is only as good as their baseline.
    """
    if not isinstance(session, Session):
        raise InputError(f"session: expected a trophies_graph Session, got {type(session).__name__}")
    C, T, H, K = session.n_cameras, session.n_frames, session.n_people, session.n_keypoints
    cams, intr = check_cameras(w_T_c, intrinsics, C, T)
    if cams.shape[1] != 1:
        raise InputError("refine_static_cameras: expected static cameras w_T_c (C×4×4)")
    if C < 2:
        raise InputError(f"refine_static_cameras: needs at least two cameras, the session has {C}")
    sub = np.unique(np.linspace(0, T - 1, min(T, int(max_frames))).round().astype(int))
    uv = session.uv[:, sub].reshape(C, len(sub), H * K, 2)  # people side by side as keypoints
    conf = np.asarray(session.conf[:, sub]).reshape(C, len(sub), H * K)
    xy, obs = undistort_observations(uv, ~np.isnan(uv[..., 0]), intr)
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


__all__ = ["Triangulation", "masked_median", "refine_static_cameras", "temporal_reference", "triangulate",
           "triangulate_observations"]
