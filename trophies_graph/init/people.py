"""Initial bodies of every person in known cameras: triangulation, skeleton fit, gap filling.

Per person (:func:`initialize_people`, one :class:`~trophies_graph.init.result.PersonInit` each):

1. **Triangulated frames** — :func:`~trophies_graph.init.triangulation.triangulate` and
   :func:`~trophies_graph.init.bodyfit.fit_body`; a frame is "triangulated" when enough keypoints
   were triangulated and the fit's median residual is small.
2. **Per-view body estimates** (``session.body_init``, the most confident view, mapped to the
   world by that view's ``w_T_c``) where not triangulated — except in short gaps between
   triangulated frames that no view sees well, where interpolation is more accurate (a
   regressor's root depth is ≈ 10 % of the distance); inside a gap the regressor's root
   translation is fused (inverse variance) with the interpolated one.
3. **Interpolation** over time (slerp / linear root, linear θ) of the rest; before the first /
   after the last good frame the nearest is held ("none").
4. **Single-view refinement** of body_init / interpolated frames against one view's 2D keypoints
   when it has enough (MAP with the priors above on the root translation and θ).

Frames: world right-handed z up; the root pose maps the canonical body frame (+y up, +z forward,
+x left) into the world. Units: metres, radians, pixels. float64 throughout.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from trophies_graph.body.estimation import EstimationBody
from trophies_graph.body.kinematics import active_theta, prepare_body
from trophies_graph.body.model import BodyModel
from trophies_graph.errors import InputError
from trophies_graph.geometry import exp_so3, log_so3
from trophies_graph.init.bodyfit import batched_lm, column_index, fit_body, theta_observed, theta_prior_sigma
from trophies_graph.init.common import check_cameras, one_blas_thread, to_camera, undistort_observations
from trophies_graph.init.result import SOURCES, PersonInit
from trophies_graph.init.triangulation import (
    Triangulation,
    masked_median,
    refine_static_cameras,
    temporal_reference,
    triangulate_observations,
)
from trophies_graph.session import Session  # the session module sits above the people stage's tests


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
        xc, yc, zc = to_camera(fk.points, Rc, tc)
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
        Jm = Dw @ np.concatenate([fk.d_root, fk.d_theta[..., column_index(cols)]], axis=-1)
        return r, Jm, None, base

    out = batched_lm(linearize, roots, theta, betas, cols=cols, prior_mean=theta.copy(), prior_prec=theta_prec,
              robust=("cauchy", robust_px), iters=iters, root_prior=(roots[:, :3, 3].copy(), root_prec))
    return out[0], out[1]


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
    med = masked_median(res, np.isfinite(res))
    return np.where(np.isfinite(med), med, np.inf)


#: A person is usable when some frame has at least this many detected keypoints in some view.
MIN_USABLE_KEYPOINTS = 4


def usable_people(session) -> tuple[list[int], dict[str, str]]:
    """Which people the take can reconstruct: (indices of the usable people, refused person id →
    the reason). A person is refused when no camera detects at least
    :data:`MIN_USABLE_KEYPOINTS` of its keypoints (confidence > 0) in any frame — an estimate
    from the priors alone is not a reconstruction."""
    seen = np.isfinite(session.uv[..., 0]) & (np.asarray(session.conf) > 0)   # (C, T, H, K)
    best = seen.sum(-1).max(axis=(0, 1)) if seen.size else np.zeros(session.n_people, int)   # (H,)
    kept, refused = [], {}
    for h, pid in enumerate(session.people):
        if best[h] >= MIN_USABLE_KEYPOINTS:
            kept.append(h)
            continue
        n = int(seen[:, :, h].sum())
        refused[pid] = (f"no usable detection: at most {int(best[h])} keypoints in any camera and frame "
                        f"({n} detections over {session.n_cameras} cameras × {session.n_frames} frames; "
                        f"{MIN_USABLE_KEYPOINTS} are needed in one view)")
    return kept, refused


class _Options(NamedTuple):
    threshold_px: float
    min_points: int
    max_residual: float
    refine_min_keypoints: int
    max_interp_gap: int
    fill_weight: float
    interp_sigma: tuple[float, float]
    fit_options: dict


@one_blas_thread
def initialize_people(session, model: BodyModel, w_T_c, intrinsics=None, *, threshold_px: float = 15.0,
                      min_points: int = 6, max_residual: float = 0.08, refine_min_keypoints: int = 8,
                      max_interp_gap: int = 30, fill_weight: float = 0.3,
                      interp_sigma: tuple[float, float] = (0.02, 0.015), refine_cameras: bool = False,
                      camera_sigmas: tuple[float, float] | None = None,
                      fit_options: dict | None = None) -> list[PersonInit]:
    """Initial w_T_root, θ, β of every person of ``session`` in the cameras ``w_T_c``.

    ``w_T_c`` (C,4,4) static or (T,C,4,4) moving cameras (camera → world, metres).
    ``intrinsics``: C :class:`~trophies_graph.camera.Intrinsics` (None: the session's). Per person
    (module docstring):

    1. ``threshold_px`` is the triangulation's inlier threshold; ``fit_options`` go to
       :func:`fit_body`. A keypoint missing in a frame with ≥ ``min_points`` triangulated
       keypoints, but triangulated in ≥ 2 of frames t±1, t±2, enters the fit as their median with
       weight ``fill_weight`` (0 disables; ≈ ⅓ of a two-view point). A frame is "triangulated"
       with ≥ ``min_points`` points and a median fit residual ≤ ``max_residual`` m. θ entries no
       observed keypoint constrains (:func:`theta_observed`, e.g. legs never in view) take the
       per-view estimate's θ as prior mean.
    2. Other frames take the most confident per-view body estimate — except frames where no view
       has ≥ ``refine_min_keypoints`` detections *and* that lie in a gap of at most
       ``max_interp_gap`` frames between triangulated frames (there interpolation is far more
       accurate than the regressor's depth: docs/DECISIONS.md). Inside a gap the
       body_init root translation is fused with the interpolated one: its stated camera-frame
       ``trans_sigma`` against σ_int = ``interp_sigma[0]`` + ``interp_sigma[1]``·(frames to the
       nearest triangulated frame) (m).
    3. The remaining frames are interpolated, or hold the nearest one ("none").
    4. body_init and interpolated frames with ≥ ``refine_min_keypoints`` detections in one view
       are refined against that view's 2D keypoints (root and θ, β fixed; ``refined``), with the
       root-translation prior of 2 and a θ prior (body_init's ``theta_sigma``, else 0.5 rad).

    ``refine_cameras`` (static cameras): first make the cameras consistent with
    :func:`refine_static_cameras`, under a prior of the given cameras' stated ``camera_sigmas``
    (rad, m; default the refinement's own), and initialise the bodies in those cameras (returned
    as ``PersonInit.w_T_c``).

    Raises :class:`InputError` for bad shapes, and naming the person when it can be initialised in
    no frame at all (never triangulated — fewer than two cameras see it consistently — and no
    per-view body estimate). Documented fallback: a person never triangulated (or a one-camera
    session) but with per-view estimates is initialised from body_init alone, β the median of the
    per-view estimates if they belong to this model (else 0); ``summary["frames"]`` shows it.
    """
    if not isinstance(session, Session):
        raise InputError(f"session: expected a trophies_graph Session, got {type(session).__name__}")
    if not isinstance(model, BodyModel):
        raise InputError(f"body model: expected a BodyModel, got {type(model).__name__}")
    C, T, K = session.n_cameras, session.n_frames, session.n_keypoints
    if intrinsics is None:
        intrinsics = [c.intrinsics for c in session.cameras]
    cams, intr = check_cameras(w_T_c, intrinsics, C, T)
    cam_info = None
    if refine_cameras:
        if cams.shape[1] != 1:
            raise InputError("refine_cameras: only static cameras (C×4×4) can be refined here")
        sig = {} if camera_sigmas is None else {"sigma_rot": camera_sigmas[0], "sigma_trans": camera_sigmas[1]}
        refined_cams, cam_info = refine_static_cameras(session, cams[:, 0], intr, threshold_px=threshold_px, **sig)
        cams = refined_cams[:, None]
    cams_out = cams[:, 0].copy() if cams.shape[1] == 1 else cams.transpose(1, 0, 2, 3).copy()
    kmap = model.keypoints(session.layout)
    if kmap.n_keypoints != K:
        raise InputError(f"session has {K} keypoints per person but layout {session.layout!r} on model "
                         f"{model.name!r} has {kmap.n_keypoints}")
    fit_options = dict(fit_options or {})
    fit_options.setdefault("min_points", min_points)
    opt = _Options(threshold_px, min_points, max_residual, refine_min_keypoints, max_interp_gap, fill_weight,
                   interp_sigma, fit_options)
    results = []
    for h, pid in enumerate(session.people):
        person = _initialize_person(session, model, h, cams, intr, opt)
        person.summary["cameras_refined"] = cam_info
        person.w_T_c = cams_out
        results.append(person)
    return results


def _initialize_person(session, model, h, cams, intr, opt: _Options) -> PersonInit:
    """Stages 1–4 of the module docstring for person h."""
    t0 = time.perf_counter()
    C, T, K = session.n_cameras, session.n_frames, session.n_keypoints
    uv = session.uv[:, :, h]
    conf = np.asarray(session.conf[:, :, h])
    xy, obs = undistort_observations(uv, ~np.isnan(uv[..., 0]), intr)
    if C >= 2:
        tri = triangulate_observations(xy, obs, conf, cams, intr, threshold_px=opt.threshold_px)
    else:  # one camera: nothing to triangulate, body_init and interpolation only
        tri = Triangulation(np.full((T, K, 3), np.nan), np.zeros((C, T, K), bool), obs.sum(0),
                            np.zeros((T, K), int), np.full((T, K), np.nan), np.zeros((T, K)), xy)
    t1 = time.perf_counter()
    body_init = session.body_init
    best = _best_views(session, h, body_init) if body_init is not None else np.full(T, -1)
    fit = _fit_triangulated(model, session.layout, tri, body_init, h, best, opt)
    t2 = time.perf_counter()
    good = fit.valid & (_median_residual(fit.residual) <= opt.max_residual)
    roots = np.where(good[:, None, None], fit.w_T_root, 0.0)
    theta = np.where(good[:, None], fit.theta, 0.0)
    source = np.full(T, "none", dtype="<U12")
    source[good] = "triangulated"
    view = np.full(T, -1)
    n_det = obs.sum(-1)  # (C,T) detections per view
    supported = n_det.max(0) >= opt.refine_min_keypoints
    cams_t = np.broadcast_to(cams, (C, T, 4, 4))
    betas, use_bi, L_prior = _take_body_init(session, model, h, best, good, supported, cams_t, roots, theta,
                                            source, view, fit.betas, opt)
    anchors = good | use_bi
    if not anchors.any():
        raise InputError(
            f"person {session.people[h]!r}: cannot be initialised — never seen by two cameras with enough "
            f"consistent keypoints (at most {int(tri.n_inliers.max(initial=0))} agreeing views per "
            f"keypoint, no frame with {opt.min_points} triangulated keypoints) and no per-view body "
            "estimate (session.body_init)")
    # ---- interpolate the rest over time
    roots, theta, kind = _slerp_fill(roots, theta, anchors)
    source[kind == 1] = "interpolated"
    source[kind == 2] = "none"
    rest = kind > 0
    eye = np.eye(3)
    L_prior[rest] = eye / (opt.interp_sigma[0] + opt.interp_sigma[1] * _distance_to(anchors)[rest])[:, None, None] ** 2
    focal = np.array([[k.fx, k.fy] for k in intr])
    refined = _refine_views(model, session.layout, betas, roots, theta, source, view, supported, n_det, L_prior,
                            cams_t, focal, xy, conf, body_init, h, opt)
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
    }
    return PersonInit(session.people[h], roots, theta, np.asarray(betas, dtype=np.float64), tri.points,
                      tri.weights, tri.inliers, source, view, refined, None, summary)


def _fit_triangulated(model, layout, tri: Triangulation, body_init, h, best, opt: _Options):
    """Stage 1: the skeleton fit to the triangulated keypoints (missing ones filled from their
    neighbours in time at ``fill_weight``; θ no keypoint constrains → the regressor's θ as prior)."""
    T = len(best)
    fopts = dict(opt.fit_options)
    if best.max() >= 0 and "sigma_theta" not in fopts and "theta_mean" not in fopts:
        # θ that no observed keypoint constrains: the per-view regressor's θ as prior mean
        free = ~theta_observed(model, layout, tri.weights) & (best >= 0)[:, None]  # before filling
        tb = np.maximum(best, 0)
        th_bi = np.nan_to_num(model.theta_from_regressor(body_init.theta[tb, np.arange(T), h]))
        sig_bi = np.nan_to_num(body_init.theta_sigma[tb, np.arange(T), h], nan=1.0)
        fopts["theta_mean"] = np.where(free, th_bi, 0.0)
        fopts["sigma_theta"] = np.where(free, np.maximum(sig_bi, 0.1)[:, None], theta_prior_sigma(model)[None])
    # a keypoint missing in a frame but present around it: the temporal median, at low weight
    pts, wts = tri.points, tri.weights
    if opt.fill_weight > 0 and T > 2:
        ref = temporal_reference(tri.points)
        real = np.isfinite(tri.points[..., 0])
        miss = ~real & np.isfinite(ref[..., 0]) & (real.sum(1) >= fopts["min_points"])[:, None]
        pts = np.where(miss[..., None], ref, tri.points)
        wts = np.where(miss, opt.fill_weight, tri.weights)
    return fit_body(model, pts, layout, wts, **fopts)


def _take_body_init(session, model, h, best, good, supported, cams_t, roots, theta, source, view, betas,
                    opt: _Options):
    """Stage 2: the per-view body estimates where not triangulated (``roots``, ``theta``,
    ``source``, ``view`` updated in place). Returns (β, use (T,) bool, root-translation prior
    precision (T,3,3) world, m⁻²)."""
    T = session.n_frames
    n_th = 3 * (model.n_joints - 1)
    eye = np.eye(3)
    t_int = None
    if good.any():  # interpolation over triangulated frames: a root-translation prior elsewhere
        r_int, _, _ = _slerp_fill(roots, theta, good)
        t_int = r_int[:, :3, 3]
        L_int = eye / (opt.interp_sigma[0] + opt.interp_sigma[1] * _distance_to(good))[:, None, None] ** 2
    use_bi = np.zeros(T, bool)
    L_prior = np.zeros((T, 3, 3))
    body_init = session.body_init
    if body_init is None:
        return betas, use_bi, L_prior
    gap_len, bounded = _gaps(good)
    short = bounded & (gap_len <= opt.max_interp_gap)
    use_bi = ~good & (best >= 0) & (supported | ~short)
    if not good.any() and use_bi.any():
        n_model = model.n_model_betas if isinstance(model, EstimationBody) else model.n_betas
        if body_init.model == model.name and body_init.betas.shape[-1] == n_model:
            bb = np.median(body_init.betas[:, :, h][body_init.present[:, :, h]], axis=0)
            betas = model.from_model(bb) if isinstance(model, EstimationBody) else bb
        else:
            betas = np.asarray(model.shape_prior()[0], dtype=np.float64)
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
        theta[tb] = model.theta_from_regressor(th) if th.shape[-1] == n_th else 0.0
        source[tb] = "body_init"
        view[tb] = cb
    return betas, use_bi, L_prior


def _refine_views(model, layout, betas, roots, theta, source, view, supported, n_det, L_prior, cams_t, focal, xy,
                  conf, body_init, h, opt: _Options) -> np.ndarray:
    """Stage 4: single-view frames refined against their 2D keypoints (``roots``, ``theta``
    updated in place; ``focal`` (C,2) px); returns the (T,) refined mask."""
    T = len(source)
    n_th = 3 * (model.n_joints - 1)
    refined = np.zeros(T, bool)
    cand = ((source == "body_init") | (source == "interpolated")) & supported
    if not cand.any():
        return refined
    tr = np.flatnonzero(cand)
    most = np.argmax(n_det[:, tr], axis=0)
    cv = np.where((view[tr] >= 0) & (n_det[np.maximum(view[tr], 0), tr] >= opt.refine_min_keypoints),
                  view[tr], most)
    ths = np.full(len(tr), 0.5)
    if body_init is not None:
        sig = body_init.theta_sigma[cv, tr, h]
        ths = np.where((source[tr] == "body_init") & np.isfinite(sig), sig, ths)
    prec = np.broadcast_to((1.0 / np.maximum(ths, 1e-3) ** 2)[:, None], (len(tr), n_th))
    r_new, th_new = _refine_single_view(
        model, layout, betas, roots[tr], theta[tr], prec, L_prior[tr], cams_t[cv, tr, :3, :3],
        cams_t[cv, tr, :3, 3], focal[cv], xy[cv, tr], conf[cv, tr])
    roots[tr], theta[tr] = r_new, th_new
    refined[tr] = True
    return refined


__all__ = ["MIN_USABLE_KEYPOINTS", "PersonInit", "SOURCES", "initialize_people", "usable_people"]
