"""Factors that bring up-to-scale sources into the metric world through a Similarity3.

Conventions (verified numerically against gtsam 4.3, see tests/test_factors_alignment.py):

- ``gtsam.Similarity3`` S = (R_S, t_S, s) maps a source point p to the world as
  S(p) = s·(R_S·p + t_S); its 4×4 ``matrix()`` is [[R_S, t_S], [0, 1/s]].
- Its local coordinates in ``Values.retract`` are the right perturbation S·Exp(ξ), ξ = [ω, v, λ]
  (λ = Δ log s). gtsam's Sim(3) exponential couples the translation with ω and λ, but only at
  second order: to first order S·Exp(ξ) = (R_S·(I + [ω]×), t_S + R_S·v − λ·t_S, s·(1 + λ)), which is
  all an analytic Jacobian needs. Hence ∂S(p)/∂ξ = s·R_S·[−[p]×, I, p] and
  ∂S⁻¹(x)/∂ξ = [[y]×, −I, −y] with y = S⁻¹(x).
- Pose3 variables use gtsam's right perturbation [ω, v]. Jr⁻¹(φ) is SO(3)'s inverse right Jacobian
  (``Rot3.Logmap(R, H)``), Jl⁻¹(φ) = Jr⁻¹(φ)ᵀ.

Units: σ_rot in rad; σ_trans in the units the residual is stated in (source units for the pose
factors, see each factor). Every factor is a ``CustomFactor`` under ``noiseModel.Unit`` whose
residual is already whitened, built through :func:`factors.jacobians.custom_factor`. Bad input
raises :class:`factors.jacobians.FactorShapeError` (a ``ValueError``) naming the argument.
"""

from __future__ import annotations

import gtsam
import numpy as np

from factors.jacobians import FactorShapeError, custom_factor, positive_sigma

# --------------------------------------------------------------------------- input checks

def _array(x, shape, name: str, factor: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.shape != tuple(shape):
        raise FactorShapeError(f"{factor}: {name} has shape {a.shape}, expected {tuple(shape)}")
    if not np.all(np.isfinite(a)):
        raise FactorShapeError(f"{factor}: {name} contains NaN or inf")
    return a


def rigid(T, name: str, factor: str) -> tuple[np.ndarray, np.ndarray]:
    """(R (3,3), t (3,)) of a rigid 4×4 transform; raises FactorShapeError naming ``name`` if the
    array is not 4×4, not finite, has a last row other than [0,0,0,1], or R is not a rotation
    (‖RᵀR − I‖ > 1e-6 or det R < 0)."""
    T = _array(T, (4, 4), name, factor)
    if np.abs(T[3] - np.array([0.0, 0.0, 0.0, 1.0])).max() > 1e-9:
        raise FactorShapeError(f"{factor}: {name} last row is {T[3]}, expected [0, 0, 0, 1]")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise FactorShapeError(f"{factor}: {name} is not rigid (its 3×3 block is not a rotation); "
                               "pass a camera→world pose with an orthonormal, det +1 rotation")
    return R.copy(), T[:3, 3].copy()


def _skew(a) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _log_jr_inv(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """φ = Log(R) and Jr⁻¹(φ) (gtsam's Logmap Jacobian, finite at 0 and near π)."""
    H = np.zeros((3, 3), order="F")
    phi = gtsam.Rot3.Logmap(gtsam.Rot3(R), H)
    return np.asarray(phi, dtype=np.float64), np.array(H)


def _unpack_sim3(S: gtsam.Similarity3) -> tuple[np.ndarray, np.ndarray, float]:
    return S.rotation().matrix(), np.asarray(S.translation(), dtype=np.float64), float(S.scale())


# --------------------------------------------------------------------------- pose factors

def sim3_pose_factor(key_S: int, key_c: int, src_T_c, sigma_rot: float, sigma_trans: float) -> gtsam.CustomFactor:
    """A camera pose measured in an up-to-scale source frame (DUSt3R, SLAM), tied to the world
    camera through the source's Similarity3 S (source → world).

    Keys: S (Similarity3, 7), c (Pose3 ``w_T_c``, 6). Measurement ``src_T_c`` (4,4) = (R_m, t_m),
    camera → source. Predicted world rotation R_S·R_m, predicted world centre S(t_m).
    Residual (6)::

        E = R_mᵀ·R_Sᵀ·R_c,   φ = Log(E)                        r_rot = φ / σ_rot        (rad)
        y = S⁻¹(t_c) = R_Sᵀ·(t_c/s − t_S)                       r_t   = (y − t_m) / σ_trans
                                                                 (SOURCE units: σ_trans is stated
                                                                  in the source's units)
    Jacobians (ξ_S = [ω_S, v_S, λ], ξ_c = [ω_c, v_c])::

        ∂r_rot/∂ω_S = −Jl⁻¹(φ)·R_mᵀ / σ_rot,   ∂r_rot/∂ω_c = Jr⁻¹(φ) / σ_rot,   others 0
        ∂r_t/∂ξ_S   = [ [y]×, −I, −y ] / σ_trans
        ∂r_t/∂v_c   = R_Sᵀ·R_c / s / σ_trans,   ∂r_t/∂ω_c = 0
    """
    name = "sim3 pose factor"
    Rm, tm = rigid(src_T_c, "src_T_c", name)
    sr, st = positive_sigma(sigma_rot, "sigma_rot", name), positive_sigma(sigma_trans, "sigma_trans", name)

    def evaluate(values, jacobians):
        RS, tS, s = _unpack_sim3(values.atSimilarity3(key_S))
        P = values.atPose3(key_c)
        Rc, tc = P.rotation().matrix(), np.asarray(P.translation(), dtype=np.float64)
        phi, Jri = _log_jr_inv(Rm.T @ RS.T @ Rc)
        y = RS.T @ (tc / s - tS)
        r = np.concatenate([phi / sr, (y - tm) / st])
        if not jacobians:
            return r, None
        JS, Jc = np.zeros((6, 7)), np.zeros((6, 6))
        JS[:3, :3] = -Jri.T @ Rm.T / sr
        JS[3:, :3] = _skew(y) / st
        JS[3:, 3:6] = -np.eye(3) / st
        JS[3:, 6] = -y / st
        Jc[:3, :3] = Jri / sr
        Jc[3:, 3:] = RS.T @ Rc / (s * st)
        return r, [JS, Jc]

    return custom_factor([key_S, key_c], 6, (7, 6), evaluate, name)


def scaled_between_factor(key_S: int, key_c1: int, key_c2: int, src_T_rel, sigma_rot: float,
                          sigma_trans: float) -> gtsam.CustomFactor:
    """A relative pose of one camera between two frames measured up to scale (SLAM odometry),
    ``src_T_rel`` (4,4) = src_T_c1⁻¹·src_T_c2 = (R_rel, t_rel) in source units; only the scale s of
    the source's Similarity3 S enters (a relative pose does not see the source's rotation or origin).

    Keys: S (Similarity3, 7), c1, c2 (Pose3 ``w_T_c``, 6 each). Residual (6)::

        E = R_relᵀ·R1ᵀ·R2,  φ = Log(E)                r_rot = φ / σ_rot                 (rad)
        u = R1ᵀ·(t2 − t1) / s                          r_t   = (u − t_rel) / σ_trans     (source units)

    Jacobians::

        ∂r_rot/∂ω1 = −Jl⁻¹(φ)·R_relᵀ / σ_rot,   ∂r_rot/∂ω2 = Jr⁻¹(φ) / σ_rot
        ∂r_t/∂ω1 = [u]× / σ_trans,   ∂r_t/∂v1 = −I / (s·σ_trans),   ∂r_t/∂v2 = R1ᵀR2 / (s·σ_trans)
        ∂r_t/∂λ_S = −u / σ_trans;    ∂r/∂(ω_S, v_S) = 0 identically (S's rotation and
        translation are unobservable from this factor: give them a prior or other factors).
    """
    name = "scaled between factor"
    Rrel, trel = rigid(src_T_rel, "src_T_rel", name)
    sr, st = positive_sigma(sigma_rot, "sigma_rot", name), positive_sigma(sigma_trans, "sigma_trans", name)

    def evaluate(values, jacobians):
        s = float(values.atSimilarity3(key_S).scale())
        P1, P2 = values.atPose3(key_c1), values.atPose3(key_c2)
        R1, R2 = P1.rotation().matrix(), P2.rotation().matrix()
        t1, t2 = np.asarray(P1.translation()), np.asarray(P2.translation())
        phi, Jri = _log_jr_inv(Rrel.T @ R1.T @ R2)
        u = R1.T @ (t2 - t1) / s
        r = np.concatenate([phi / sr, (u - trel) / st])
        if not jacobians:
            return r, None
        JS, J1, J2 = np.zeros((6, 7)), np.zeros((6, 6)), np.zeros((6, 6))
        JS[3:, 6] = -u / st
        J1[:3, :3] = -Jri.T @ Rrel.T / sr
        J1[3:, :3] = _skew(u) / st
        J1[3:, 3:] = -np.eye(3) / (s * st)
        J2[:3, :3] = Jri / sr
        J2[3:, 3:] = R1.T @ R2 / (s * st)
        return r, [JS, J1, J2]

    return custom_factor([key_S, key_c1, key_c2], 6, (7, 6, 6), evaluate, name)


# --------------------------------------------------------------------------- scene points

def log_depth_factor(key_c: int, key_logs: int, key_l: int, depth: float, sigma_rel: float) -> gtsam.CustomFactor:
    """The depth of a scene point l in camera c against a depth measured up to the view's scale
    e^a (a depth / pointmap patch centroid's z), in log units — scale-free::

        z = e₃ᵀ·R_cᵀ·(l − t_c)          (depth of l along the camera's optical axis, m)
        r = (log z − a − log depth) / σ_rel          (1 row; σ_rel: relative depth error)

    Scaling the world (cameras, points) and the view scale together leaves r unchanged, so
    residuals that come from modelling error (a patch is not a point) cannot pull the world
    smaller, as a residual in metres would; the metric scale comes from the priors on a alone.
    Jacobians (p = R_cᵀ(l − t_c), right perturbation of c: δp = p×ω − v)::

        ∂r/∂ω = [−p₁, p₀, 0] / (z σ)   (δz = (p × ω)₃),   ∂r/∂v = −e₃ᵀ / (z σ),
        ∂r/∂a = −1/σ,   ∂r/∂l = e₃ᵀ R_cᵀ / (z σ).

    Behind the camera (z ≤ 1 mm) the residual is evaluated at z = 1 mm with zero Jacobians of
    c and l (the point's projection factors bring it back)."""
    name = "log depth factor"
    if not (np.isfinite(depth) and depth > 0):
        raise FactorShapeError(f"{name}: depth must be finite and > 0, got {depth!r}")
    sig = positive_sigma(sigma_rel, "sigma_rel", name)
    log_d = float(np.log(depth))

    def evaluate(values, jacobians):
        P = values.atPose3(key_c)
        Rc, tc = P.rotation().matrix(), np.asarray(P.translation(), dtype=np.float64)
        p = Rc.T @ (np.asarray(values.atPoint3(key_l), dtype=np.float64) - tc)
        a = float(values.atVector(key_logs)[0])
        z = p[2]
        ok = z > 1e-3
        r = np.array([(np.log(max(z, 1e-3)) - a - log_d) / sig])
        if not jacobians:
            return r, None
        g = (1.0 / (z * sig)) if ok else 0.0
        Jc = np.array([[-p[1] * g, p[0] * g, 0.0, 0.0, 0.0, -g]])
        Ja = np.array([[-1.0 / sig]])
        Jl = (g * Rc[:, 2]).reshape(1, 3)
        return r, [Jc, Ja, Jl]

    return custom_factor([key_c, key_logs, key_l], 1, (6, 1, 3), evaluate, name)
