"""Marginal covariances of a solved graph (batch ``gtsam.Marginals``, online ``ISAM2``) and their
propagation to 3D joints and keypoints.

Gauge and frames (applies to every covariance returned here): the world frame is fixed by the
camera priors (the rig calibration, ``camera_source``), not by holding any variable constant. All
covariances are therefore **absolute**: uncertainty w.r.t. the world frame those priors define,
including the uncertainty of the gauge itself (where the rig puts the world). Two cameras' centre
covariances share that gauge part; use :meth:`BatchCovariances.joint` when cross-covariances
matter (relative quantities). With ``cameras="frozen"`` the cameras are not variables and have no
covariance; bodies are then uncertain w.r.t. the frozen cameras only.

Tangent conventions (``docs/ARCHITECTURE.md``): a Pose3 ``w_T_x`` is perturbed on the right,
``w_T_x · Exp(ξ)``, ξ = [ω (rad), v (m)], both expressed in the frame x (camera / root frame).
Positions (camera centre, root, joints) are in world coordinates, metres. θ in rad, β unitless.

The covariances are those of the Gauss–Newton linearisation at the estimate (Laplace
approximation, first order). With a robust loss they are those of the robustified residuals
linearised at the estimate (down-weighted detections count less), which is optimistic for Gaussian
noise: calibrated covariances want ``loss="l2"`` on outlier-free data, and keypoint weights and
σ_px that match the detector (``trophies_graph.bench.covariance`` measures this: NEES).

Cost: one ``gtsam.Marginals`` (a full elimination, ≈ 50 ms at T = 50, see ``bench covariance``)
per :class:`BatchCovariances`, then one (joint) marginal query per accessor call.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import gtsam
import numpy as np

from trophies_graph import keys as K
from trophies_graph.body.builtin import BuiltinBody
from trophies_graph.body.kinematics import forward_kinematics
from trophies_graph.body.model import N_THETA
from trophies_graph.errors import InputError


def optimized_values(problem, estimate) -> gtsam.Values:
    """gtsam Values of ``problem``'s variables at ``estimate`` (the solver's output).

    Cameras from ``estimate.w_T_c[0]`` (static), roots, the reduced active θ and β. Per-frame shape
    problems (``per_frame``) keep one β per frame that the Estimate does not hold: pass the
    solver's Values to :class:`BatchCovariances` instead.
    """
    if problem.config.per_frame:
        raise InputError("per-frame problems: pass the optimised gtsam.Values explicitly")
    v = gtsam.Values()
    if problem.config.cameras == "variable":
        for i in range(estimate.w_T_c.shape[1]):
            v.insert(K.camera(i), gtsam.Pose3(np.asarray(estimate.w_T_c[0, i])))
    for h in problem.people:
        p = estimate.people[h]
        v.insert(K.shape(h), np.asarray(p.betas, dtype=np.float64))
        for t in problem.frames:
            v.insert(K.root(h, int(t)), gtsam.Pose3(np.asarray(p.w_T_root[t])))
            v.insert(K.theta(h, int(t)), np.asarray(p.theta[t], dtype=np.float64)[problem.active])
    missing = [k for k in problem.values.keys() if not v.exists(k)]
    if missing:
        raise InputError(f"estimate lacks {len(missing)} variables of the problem, e.g. "
                         f"{K.describe(missing[0])}")
    return v


def _sym(a: np.ndarray) -> np.ndarray:
    return 0.5 * (a + np.swapaxes(a, -1, -2))


class BatchCovariances:
    """Marginal covariances of a batch solution; ``gtsam.Marginals`` built lazily, once.

    ``BatchCovariances(result)`` with a :class:`~trophies_graph.solvers.batch.BatchResult`, or
    ``BatchCovariances(problem=..., values=..., model=...)``. ``model`` (the body model) is needed
    only for propagation to joints / keypoints (default: the built-in body).

    Every covariance is absolute, in the world frame fixed by the camera priors (see the module
    docstring): it includes the gauge uncertainty. Building raises gtsam's indeterminate-system
    error if the graph does not determine every variable (DESIGN.md: no hidden gauge freedom).
    """

    def __init__(self, result=None, *, problem=None, values: gtsam.Values | None = None, model=None):
        if result is not None:
            problem = result.problem
            if values is None:
                values = result.values if getattr(result, "values", None) is not None else \
                    optimized_values(problem, result.estimate)
        if problem is None or values is None:
            raise InputError("BatchCovariances needs a BatchResult, or problem= and values=")
        self.problem, self.values = problem, values
        if model is None:
            model = BuiltinBody()
        self.model = model
        self._marginals: gtsam.Marginals | None = None
        self.build_s = float("nan")

    # ------------------------------------------------------------------ core
    @property
    def marginals(self) -> gtsam.Marginals:
        """The cached ``gtsam.Marginals`` (built on first use; ``build_s`` records its wall time)."""
        if self._marginals is None:
            t0 = time.perf_counter()
            self._marginals = gtsam.Marginals(self.problem.graph, self.values)
            self.build_s = time.perf_counter() - t0
        return self._marginals

    def _check(self, key):
        if not self.values.exists(key):
            kind, owner, frame = K.describe(key)
            raise InputError(f"no variable {kind} (owner {owner}, frame {frame}) in this problem"
                             + (" (cameras are frozen)" if kind == "camera" else ""))

    def marginal(self, key: int) -> np.ndarray:
        """Marginal covariance of one variable in its own tangent space (d×d)."""
        self._check(key)
        return _sym(np.asarray(self.marginals.marginalCovariance(key)))

    def joint(self, keys) -> np.ndarray:
        """Joint marginal covariance of ``keys`` (Σdᵢ × Σdᵢ), blocks in the order given, each
        in its variable's tangent space; cross-covariances included (absolute, rig gauge)."""
        keys = [int(k) for k in keys]
        for k in keys:
            self._check(k)
        if len(keys) == 1:
            return self.marginal(keys[0])
        kv = gtsam.KeyVector(keys)
        jm = self.marginals.jointMarginalCovariance(kv)
        blocks = [[np.asarray(jm.at(a, b)) for b in keys] for a in keys]
        return _sym(np.block(blocks))

    # ------------------------------------------------------------------ cameras
    def camera_pose(self, i: int) -> np.ndarray:
        """(6,6) covariance of static camera ``i``'s pose ``w_T_c``: tangent [ω, v] of the right
        perturbation ``w_T_c·Exp(ξ)`` (camera frame; rad, m); absolute (rig-prior gauge)."""
        return self.marginal(K.camera(i))

    def camera_center(self, i: int) -> np.ndarray:
        """(3,3) world covariance (m²) of camera ``i``'s centre; absolute (rig-prior gauge).
        First order: δc = R_wc δv."""
        R = self.values.atPose3(K.camera(i)).rotation().matrix()
        return _sym(R @ self.camera_pose(i)[3:, 3:] @ R.T)

    def camera_centers(self) -> np.ndarray:
        """(3C,3C) joint world covariance of all camera centres, cross terms included."""
        C = sum(1 for k in self.values.keys() if K.describe(k)[0] == "camera")
        S = self.joint([K.camera(i) for i in range(C)])
        J = np.zeros((3 * C, 6 * C))
        for i in range(C):
            J[3 * i:3 * i + 3, 6 * i + 3:6 * i + 6] = self.values.atPose3(K.camera(i)).rotation().matrix()
        return _sym(J @ S @ J.T)

    # ------------------------------------------------------------------ bodies
    def root_pose(self, h: int, t: int) -> np.ndarray:
        """(6,6) covariance of person ``h``'s root ``w_T_root`` in frame ``t``: right perturbation
        [ω, v] in the root frame (rad, m); absolute (rig-prior gauge)."""
        return self.marginal(K.root(h, t))

    def root_position(self, h: int, t: int) -> np.ndarray:
        """(3,3) world covariance (m²) of the root (pelvis) position; absolute (rig-prior gauge)."""
        R = self.values.atPose3(K.root(h, t)).rotation().matrix()
        return _sym(R @ self.root_pose(h, t)[3:, 3:] @ R.T)

    def _shape_key(self, h: int, t: int) -> int:
        return K.shape(h, t) if self.problem.config.per_frame else K.shape(h)

    def _inactive_variance(self) -> np.ndarray:
        """(69,) prior variance of every θ entry (the marginal of an inactive entry: no
        measurement touches it, so it keeps its prior N(0, σ_θ²), independent of the rest)."""
        return np.broadcast_to(np.asarray(self.problem.config.theta_sigmas, float), (N_THETA,)) ** 2

    def theta(self, h: int, t: int, inactive: str = "nan") -> np.ndarray:
        """(69,69) covariance (rad²) of θ (axis-angle per joint in its parent frame).

        Only the active entries (``problem.active``, those moving a keypoint of the layout) are
        variables. ``inactive``: ``"nan"`` (default) puts NaN in their rows and columns (not
        estimated); ``"prior"`` puts their prior variance σ_θ² on the diagonal and 0 elsewhere
        (their exact marginal under the graph's model); ``"zero"`` puts 0.
        """
        a = self.problem.active
        S = self.marginal(K.theta(h, t))
        return self._theta_full(S, a, inactive)

    def _theta_full(self, S, a, inactive):
        if inactive not in ("nan", "prior", "zero"):
            raise InputError(f"inactive: 'nan', 'prior' or 'zero', got {inactive!r}")
        out = np.full((N_THETA, N_THETA), np.nan if inactive == "nan" else 0.0)
        out[np.ix_(a, a)] = S
        if inactive == "prior":
            ina = np.setdiff1d(np.arange(N_THETA), a)
            out[ina, ina] = self._inactive_variance()[ina]
        return out

    def shape(self, h: int, t: int = 0) -> np.ndarray:
        """(B,B) covariance of person ``h``'s shape β (``t`` only for per-frame shape)."""
        return self.marginal(self._shape_key(h, t))

    def body_state(self, h: int, t: int) -> np.ndarray:
        """(6+69+B)² joint covariance of x = [ξ_root, θ (69, full), β] in frame ``t``.

        Root block: right perturbation [ω, v] in the root frame; inactive θ entries carry their
        prior variance (independent, see :meth:`theta`); absolute (rig-prior gauge).
        """
        a = self.problem.active
        A, B = len(a), self.model.n_betas
        S = self.joint([K.root(h, t), K.theta(h, t), self._shape_key(h, t)])
        n = 6 + N_THETA + B
        idx = np.concatenate([np.arange(6), 6 + a, 6 + N_THETA + np.arange(B)])
        out = np.zeros((n, n))
        out[np.ix_(idx, idx)] = S
        ina = np.setdiff1d(np.arange(N_THETA), a)
        out[6 + ina, 6 + ina] = self._inactive_variance()[ina]
        assert S.shape == (6 + A + B, 6 + A + B)
        return out

    def points(self, h: int, t: int, layout: str = "joints", full: bool = False) -> "PointCovariances":
        """World 3D points of ``layout`` (default the skeleton joints) of person ``h`` in frame
        ``t`` and their covariances, Σ_p = J Σ_x Jᵀ with J = [∂p/∂ξ_root, ∂p/∂θ, ∂p/∂β] from the
        forward-kinematics Jacobians and Σ_x = :meth:`body_state` (first order, at the estimate).

        ``cov`` (K,3,3) per point (m², world, absolute: rig-prior gauge); with ``full`` also the
        joint (3K,3K) covariance of all points of the frame (cross terms between joints).
        """
        root = self.values.atPose3(K.root(h, t)).matrix()
        theta = np.zeros(N_THETA)
        theta[self.problem.active] = self.values.atVector(K.theta(h, t))
        betas = np.asarray(self.values.atVector(self._shape_key(h, t)))
        fk = forward_kinematics(self.model, root[None], theta[None], betas, layout=layout, jacobians=True)
        J = np.concatenate([fk.d_root[0], fk.d_theta[0], fk.d_beta[0]], axis=-1)  # (K,3,n)
        S = self.body_state(h, t)
        return propagate(fk.points[0], J, S, full)


def covariance_arrays(cov: BatchCovariances, joints: bool = True, layout: str = "joints") -> dict[str, np.ndarray]:
    """Plain arrays for ``Estimate.covariances`` (persisted with the estimate), all absolute in the
    rig-prior world frame: ``camera_pose`` (C,6,6) [ω, v] right perturbation, ``camera_center``
    (C,3,3) m²; per person h ``person{h}/root_pose`` (T,6,6), ``person{h}/root_position``
    (T,3,3), ``person{h}/shape`` (B,B) and, with ``joints``, ``person{h}/points`` (T,K,3,3) m²
    of ``layout``. Frames outside the problem are NaN."""
    out: dict[str, np.ndarray] = {}
    if cov.problem.config.cameras == "variable":
        C = sum(1 for k in cov.values.keys() if K.describe(k)[0] == "camera")
        out["camera_pose"] = np.stack([cov.camera_pose(i) for i in range(C)])
        out["camera_center"] = np.stack([cov.camera_center(i) for i in range(C)])
    T = int(np.max(cov.problem.frames)) + 1
    for h in cov.problem.people:
        rp, rc = np.full((T, 6, 6), np.nan), np.full((T, 3, 3), np.nan)
        pts = None
        for t in cov.problem.frames:
            t = int(t)
            rp[t] = cov.root_pose(h, t)
            rc[t] = cov.root_position(h, t)
            if joints:
                pc = cov.points(h, t, layout).cov
                if pts is None:
                    pts = np.full((T,) + pc.shape, np.nan)
                pts[t] = pc
        out[f"person{h}/root_pose"], out[f"person{h}/root_position"] = rp, rc
        if not cov.problem.config.per_frame:
            out[f"person{h}/shape"] = cov.shape(h)
        if pts is not None:
            out[f"person{h}/points"] = pts
    return out


@dataclass
class PointCovariances:
    """World points (K,3) m, per-point covariances ``cov`` (K,3,3) m², optional ``full``
    (3K,3K) joint covariance; world frame of the camera priors (absolute, gauge included)."""

    points: np.ndarray
    cov: np.ndarray
    full: np.ndarray | None = None

    def sigma_mm(self) -> np.ndarray:
        """(K,) rms 3D standard deviation √(tr Σ_k / 3) in mm."""
        return 1e3 * np.sqrt(np.trace(self.cov, axis1=1, axis2=2) / 3.0)


def propagate(points: np.ndarray, J: np.ndarray, S: np.ndarray, full: bool = False) -> PointCovariances:
    """Σ_k = J_k S J_kᵀ for every point, vectorised: ``J`` (K,3,n), ``S`` (n,n)."""
    cov = _sym(np.einsum("kia,ab,kjb->kij", J, S, J, optimize=True))
    F = None
    if full:
        Jf = J.reshape(-1, J.shape[-1])
        F = _sym(Jf @ S @ Jf.T)
    return PointCovariances(np.asarray(points), cov, F)


# ---------------------------------------------------------------------- online (iSAM2)
def online_marginals(isam, keys) -> tuple[dict[int, np.ndarray], float]:
    """``isam.marginalCovariance(key)`` for each key (e.g. the newest frame's root and θ) and the
    wall time in ms of the whole query. ``isam``: a ``gtsam.ISAM2`` or an
    ``IncrementalFixedLagSmoother`` (e.g. ``OnlineEstimator.isam``); the covariance is that of
    iSAM2's Bayes tree, i.e. linearised at its linearisation point (which, with relinearisation
    off, is not the returned estimate: the two differ by one pending Gauss–Newton step). Same gauge and tangent conventions as the batch
    covariances (absolute, rig-prior gauge when the cameras carry priors; right perturbation)."""
    t0 = time.perf_counter()
    out = {int(k): _sym(np.asarray(isam.marginalCovariance(int(k)))) for k in keys}
    return out, 1e3 * (time.perf_counter() - t0)


def newest_frame_keys(h: int, t: int) -> list[int]:
    """Keys of person ``h``'s state in frame ``t`` (root, θ) for :func:`online_marginals`."""
    return [K.root(h, t), K.theta(h, t)]


def isam_from_problem(problem, values: gtsam.Values, relinearize_skip: int = 1) -> gtsam.ISAM2:
    """An ISAM2 holding ``problem.graph`` linearised at ``values`` (one batch update): a stand-in
    for the online estimator's state, used to test :func:`online_marginals` against Marginals."""
    params = gtsam.ISAM2Params()
    params.relinearizeSkip = relinearize_skip
    isam = gtsam.ISAM2(params)
    isam.update(problem.graph, values)
    return isam


def _factor_frame(factor) -> int:
    """Latest frame among a factor's body keys (−1 for globals only: cameras, shapes)."""
    t = -1
    for k in factor.keys():
        kind, _, frame = K.describe(k)
        if kind in ("root", "theta"):
            t = max(t, frame)
    return t


def isam_replay(problem, values: gtsam.Values, on_frame=None) -> gtsam.ISAM2:
    """Feed ``problem.graph``, linearised once at ``values``, to a fresh ISAM2 frame by frame (each
    linear factor, as a ``LinearContainerFactor``, enters with its latest frame; globals with the
    first), as an online estimator would: the newest frame's keys end at the root of the Bayes
    tree. The batched keypoint projector reads every frame at once, so the nonlinear factors
    themselves cannot be replayed before all frames exist. ``on_frame(isam, t)`` is called after
    each update (e.g. to time a newest-key covariance query). Returns the ISAM2."""
    lin = problem.graph.linearize(values)
    by_frame: dict[int, list] = {}
    for i in range(lin.size()):
        f = lin.at(i)
        if f is None:
            continue
        by_frame.setdefault(max(0, _factor_frame(f)), []).append(f)
    params = gtsam.ISAM2Params()
    params.relinearizeSkip = 1 << 30   # hold the given linearisation point (a replay, not a solve)
    isam, present = gtsam.ISAM2(params), set()
    for t in sorted(by_frame):
        g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        for f in by_frame[t]:
            sub = gtsam.Values()
            for k in f.keys():
                _insert(sub, k, values)
                if k not in present:
                    present.add(k)
                    _insert(v, k, values)
            g.add(gtsam.LinearContainerFactor(f, sub))
        isam.update(g, v)
        if on_frame is not None:
            on_frame(isam, t)
    return isam


def _insert(dst: gtsam.Values, k: int, src: gtsam.Values):
    if K.describe(k)[0] in ("root", "camera"):
        dst.insert(k, src.atPose3(k))
    else:
        dst.insert(k, src.atVector(k))


__all__ = ["BatchCovariances", "PointCovariances", "covariance_arrays", "isam_from_problem", "isam_replay", "newest_frame_keys",
           "online_marginals", "optimized_values", "propagate"]
