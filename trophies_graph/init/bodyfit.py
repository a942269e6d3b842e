"""Inverse kinematics of a body model to 3D keypoints, and the batched robust LM behind it.

:func:`fit_body`: root by weighted Kabsch of the torso keypoints against the rest pose, limbs by
aligning rest bones to the observed bone directions (swing), then batched Levenberg–Marquardt over
all frames at once (one root [ω, v] + θ system per frame, the shape β shared and eliminated by a
Schur complement), anatomical priors on the unobservable joints (spine, neck, collars;
:data:`~trophies_graph.body.priors.IK_THETA_SIGMA`) and robust (Huber → Cauchy) reweighting.
:func:`batched_lm` is that solver, reused by the single-view refinement of the people stage.

Frames: world right-handed z up; the root pose maps the canonical body frame (+y up, +z forward,
+x left) into the world. Units: metres, radians. float64 throughout.
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Sequence

import numpy as np

from trophies_graph.body.estimation import EstimationBody
from trophies_graph.body.kinematics import active_theta, prepare_body
from trophies_graph.body.model import BodyModel
from trophies_graph.body.priors import IK_THETA_SIGMA, ik_theta_sigmas
from trophies_graph.errors import InputError, check_array
from trophies_graph.geometry import exp_so3
from trophies_graph.init.common import one_blas_thread

#: Joints whose keypoints fix the root orientation (Kabsch against the rest pose).
TORSO_JOINTS: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "spine2", "spine3", "neck",
    "left_collar", "right_collar", "left_shoulder", "right_shoulder",
)

#: Columns of a frame's root in the batched LM: [ω, v].
N_ROOT = 6


def theta_prior_sigma(model: BodyModel, default: float = 1.0) -> np.ndarray:
    """(3(J−1),) inverse-kinematics prior σ (rad) per θ entry of ``model`` (:data:`IK_THETA_SIGMA`)."""
    return ik_theta_sigmas(model.joint_names, default)


def column_index(cols: np.ndarray):
    """A slice when ``cols`` is one contiguous run (fast views), else the index array."""
    if len(cols) and (np.diff(cols) == 1).all():
        return slice(int(cols[0]), int(cols[-1]) + 1)
    return cols


def robust_rho(s: np.ndarray, kind: str, c: float) -> tuple[np.ndarray, np.ndarray]:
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


def retract_frames(roots: np.ndarray, theta: np.ndarray, delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Right perturbation of the root, R·Exp(ω), t + R v, and θ + δθ (delta = [ω, v, δθ])."""
    out = roots.copy()
    out[:, :3, :3] = roots[:, :3, :3] @ exp_so3(delta[:, :3])
    out[:, :3, 3] = roots[:, :3, 3] + np.einsum("nij,nj->ni", roots[:, :3, :3], delta[:, 3:6])
    return out, theta + delta[:, N_ROOT:]


#: linearize(roots, theta, beta, jacobians) -> (r (N,G,d), J_x (N,G,d,P) or None, J_β (N,G,d,B) or
#: None, base weights (N,G)); J_x columns: root [ω, v] then the θ entries listed in ``cols``.
Linearize = Callable[[np.ndarray, np.ndarray, np.ndarray, bool], tuple]


def batched_lm(linearize: Linearize, roots, theta, beta, *, cols, prior_mean, prior_prec, robust, iters: int,
        beta_prec=None, beta_mean=None, root_prior=None, lam=None, tol: float = 1e-7):
    """Batched Levenberg–Marquardt over N frames (root [ω, v] and θ[cols] each), optionally with
    a shape β shared by all frames (``beta_prec`` not None: β is a variable with prior
    precision ``beta_prec`` (B,) around ``beta_mean`` (B,; default 0), eliminated by a Schur
    complement of the per-frame blocks).

    Cost: Σ_frames [Σ_g w_g ρ(‖r_g‖²) + Σ_cols p (θ − θ₀)² + (t − t₀)ᵀ Λ (t − t₀)] + Σ (β − β̄)² p_β,
    t the root translation, ``root_prior`` = (t₀ (N,3), Λ (N,3,3)) or None, ρ = ``robust`` (kind,
    scale) with IRLS weights ρ' in the Gauss–Newton matrix; Marquardt damping λ_t·diag per frame
    (accepted ×0.3, rejected ×10) and λ_β on the reduced β system. With β free a step is taken
    when the total cost drops; frames whose own cost rose keep their previous pose.
    Returns (roots, theta, beta, lam (N,), cost (N,), iterations run).
    """
    N, n_th = theta.shape
    cols = np.asarray(cols, dtype=int)
    P = N_ROOT + len(cols)
    fit_beta = beta_prec is not None
    b_mean = 0.0 if beta_mean is None else np.asarray(beta_mean, dtype=np.float64)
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
        rho, drho = robust_rho(s_, kind, c)
        dth = th - prior_mean
        cb = float(beta_prec @ ((b - b_mean) ** 2)) if fit_beta else 0.0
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
        A[:, dix[N_ROOT:], dix[N_ROOT:]] += pp
        g[:, N_ROOT:] += pp * (theta[:, cols] - prior_mean[:, cols])
        if root_prior is not None:  # t(v) = t + R v: ∂t/∂v = R
            Rt = roots[:, :3, :3]
            A[:, 3:6, 3:6] += Rt.transpose(0, 2, 1) @ root_prior[1] @ Rt
            g[:, 3:6] += np.einsum("nji,njk,nk->ni", Rt, root_prior[1], roots[:, :3, 3] - root_prior[0])
        A[:, dix, dix] += lam[:, None] * A[:, dix, dix] + 1e-9
        if fit_beta:
            Jbf = Jb.reshape(N, -1, Jb.shape[-1])
            Cb = JW.transpose(0, 2, 1) @ Jbf  # (N,P,B)
            Y = np.linalg.solve(A, np.concatenate([g[..., None], Cb], axis=-1))
            Jb2 = Jbf.reshape(-1, Jbf.shape[-1])  # (N·M, B): the β normal matrix through BLAS
            S = (Jb2 * Wr.reshape(-1, 1)).T @ Jb2 - Cb.reshape(-1, Cb.shape[-1]).T @ Y[..., 1:].reshape(-1, Cb.shape[-1])
            S += np.diag(beta_prec)
            S[np.diag_indices_from(S)] *= 1.0 + lam_b
            gb = np.einsum("nm,nmb,nm->b", Wr, Jbf, rf) + beta_prec * (beta - b_mean)
            db = np.linalg.solve(S, -(gb - np.einsum("npb,np->b", Cb, Y[..., 0])))
            dx = -(Y[..., 0] + Y[..., 1:] @ db)
        else:
            db = 0.0
            dx = -np.linalg.solve(A, g[..., None])[..., 0]
        delta = np.zeros((N, N_ROOT + n_th))
        delta[:, :N_ROOT] = dx[:, :N_ROOT]
        delta[:, N_ROOT + cols] = dx[:, N_ROOT:]
        roots_n, theta_n = retract_frames(roots, theta, delta)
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


def rest_keypoints(model, layout, betas) -> np.ndarray:
    kern = prepare_body(model, layout, betas)
    return kern.forward_kinematics(np.eye(4)[None], np.zeros((1, kern.n_theta))).points[0]


def _init_pose(model, layout, betas, sk: _Skeleton, y, w, theta0):
    """Root by Kabsch of the torso keypoints (all keypoints if that fails), limbs by swing,
    other joints at ``theta0`` (N,69).

    y (N,K,3), w (N,K). Returns roots (N,4,4), theta (N,69), ok (N,).
    """
    N = len(y)
    rest = rest_keypoints(model, layout, betas)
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


def _fit_inputs(model, points, layout, weights, betas, sigma_point, sigma_theta, theta_mean, sigma_beta,
                robust_scale):
    """Checked inputs of :func:`fit_body`: targets y (T,K,3) (0 where missing), weights (T,K) (0
    where missing), β start (B,), σ_θ (T,69) and θ̄ (T,69)."""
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
    for name, v in (("sigma_point", sigma_point), ("sigma_beta", sigma_beta), ("robust_scale", robust_scale)):
        if not (np.isfinite(v) and v > 0):
            raise InputError(f"{name}: expected a positive number, got {v}")
    beta = np.asarray(model.shape_prior(sigma_beta)[0], dtype=np.float64).copy() if betas is None else \
        model.check_betas(betas).copy()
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
    return y, w, beta, sig_th, th_mean


@one_blas_thread
def _robust_schedule(rounds: int, robust_scale: float) -> list:
    """The robust loss of each LM round: Huber at 4·scale, Cauchy at 2× and 1× scale (m); one
    round: Cauchy at the scale."""
    if rounds == 1:
        return [("cauchy", robust_scale)]
    return [("huber", 4.0 * robust_scale), ("cauchy", 2.0 * robust_scale), ("cauchy", robust_scale)]


def _fit_unbounded(model: BodyModel, points, layout: str, weights, betas, options: dict) -> BodyFit:
    """:func:`fit_body` of a model with bounded shape entries in its unbounded coordinates
    (:class:`~trophies_graph.body.estimation.EstimationBody`); β returned in the model's own."""
    body = EstimationBody(model, layout, offsets=False)
    start = None if betas is None else body.from_model(model.check_betas(betas))
    fit = fit_body(body, points, layout, weights, betas=start, fit_betas=True, **options)
    return fit._replace(betas=body.model_betas(fit.betas))


def fit_body(model: BodyModel, points, layout: str = "joints", weights=None, *, betas=None,
             fit_betas: bool = True, sigma_point: float = 0.02, sigma_theta=None, theta_mean=None,
             sigma_beta: float = 1.0, robust_scale: float = 0.05, rounds: int = 3,
             iterations: Sequence[int] = (3, 2, 2), min_points: int = 6) -> BodyFit:
    """Inverse kinematics of ``model`` to world keypoints ``points`` (T,K,3) m of ``layout``.

    ``weights`` (T,K) ≥ 0 (default 1; NaN points get 0). Cost per frame:
    Σ_k (w_k/σ_p²) ρ(‖p_k(x) − y_k‖²) + Σ ((θ − θ̄)/σ_θ)², plus Σ ((β − β̄)/σ_β)² once for all
    frames; σ_p = ``sigma_point`` (m); σ_θ = ``sigma_theta`` (rad; scalar, (69,) or (T,69); default
    :func:`theta_prior_sigma`: anatomical ranges for the unobservable spine / neck / collars, 1 rad
    elsewhere), θ̄ = ``theta_mean`` ((T,69), default 0); β̄, σ_β = the model's shape prior
    (:meth:`BodyModel.shape_prior` with scale ``sigma_beta``; the built-in body: 0 and
    ``sigma_beta``). A model with bounded shape entries (Anny) is fitted in unbounded coordinates
    (:class:`~trophies_graph.body.estimation.EstimationBody`), so β stays inside its bounds; the
    result is the model's own β.

    Initialisation: root by weighted Kabsch of the torso keypoints against the rest pose, limbs by
    swinging each rest bone onto its observed direction (other joints start at θ̄). Then
    ``rounds`` robust stages (Huber at 4·``robust_scale``, Cauchy at 2× and 1× ``robust_scale``
    m) of batched Levenberg–Marquardt, ``iterations[r]`` each, over all frames at once: per frame
    a root [ω, v] + θ system, β shared and eliminated by a Schur complement (``fit_betas``;
    ``betas`` (B,) is the start, default 0). Frames with fewer than ``min_points`` weighted points
    are not fitted (``valid`` False, NaN pose).
    """
    if fit_betas and not isinstance(model, EstimationBody) and isinstance(model, BodyModel) \
            and np.isfinite(np.asarray(model.shape_bounds())).any():
        return _fit_unbounded(model, points, layout, weights, betas, dict(
            sigma_point=sigma_point, sigma_theta=sigma_theta, theta_mean=theta_mean, sigma_beta=sigma_beta,
            robust_scale=robust_scale, rounds=rounds, iterations=iterations, min_points=min_points))
    y, w, beta, sig_th, th_mean = _fit_inputs(model, points, layout, weights, betas, sigma_point, sigma_theta,
                                              theta_mean, sigma_beta, robust_scale)
    T, K = w.shape
    B = model.n_betas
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
    idx, yv, wv, roots, theta = idx[ok], yv[ok], wv[ok], roots[ok], theta[ok]
    pm, pprec = th_mean[idx], 1.0 / sig_th[idx] ** 2
    if len(idx) == 0:
        return BodyFit(out_roots, out_theta, beta, valid, resid, 0)
    base = wv / sigma_point ** 2
    cols = active_theta(model, layout)
    beta_mean, beta_sigma = (np.asarray(a, dtype=np.float64) for a in model.shape_prior(sigma_beta))
    beta_prec = 1.0 / beta_sigma ** 2 if (fit_betas and B) else None
    schedule = _robust_schedule(rounds, robust_scale)
    ci = column_index(cols)
    Jbuf = np.empty(yv.shape + (N_ROOT + len(cols),))

    def linearize(R_, th_, b_, jac):
        fk = prepare_body(model, layout, b_).forward_kinematics(R_, th_, jacobians=jac)
        r = fk.points - yv
        if not jac:
            return r, None, None, base
        Jbuf[..., :N_ROOT] = fk.d_root
        Jbuf[..., N_ROOT:] = fk.d_theta[..., ci]
        return r, Jbuf, fk.d_beta, base

    total = 0
    lam = None
    for rnd in range(rounds):
        robust = schedule[min(rnd, len(schedule) - 1)]
        roots, theta, beta, lam, _, n = batched_lm(linearize, roots, theta, beta, cols=cols, prior_mean=pm,
                                            prior_prec=pprec, robust=robust,
                                            iters=iters[rnd], beta_prec=beta_prec, beta_mean=beta_mean, lam=lam)
        total += n
    kern = prepare_body(model, layout, beta)
    fk = kern.forward_kinematics(roots, theta)
    rv = np.linalg.norm(fk.points - yv, axis=-1)
    resid[idx] = np.where(wv > 0, rv, np.nan)
    out_roots[idx], out_theta[idx] = roots, theta
    return BodyFit(out_roots, out_theta, beta, valid, resid, total)


__all__ = ["BodyFit", "IK_THETA_SIGMA", "N_ROOT", "TORSO_JOINTS", "batched_lm", "column_index", "fit_body",
           "rest_keypoints", "retract_frames", "robust_rho", "theta_observed", "theta_prior_sigma"]
