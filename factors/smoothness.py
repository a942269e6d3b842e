"""Constant-velocity priors: second differences of poses and of vectors over three frames.

Pose3 (keys x0, x1, x2 at consecutive frames, right perturbations ξ = [ω, v]; dimension 6)::

    r = [ (Log(R0ᵀR1) − Log(R1ᵀR2)) / σ_rot ;  (p2 − 2 p1 + p0) / σ_trans ]

    with φa = Log(R0ᵀR1), φb = Log(R1ᵀR2), Jr⁻¹ the inverse right Jacobian of SO(3), Jl⁻¹ = Jr⁻¹ᵀ:
    ∂r_rot/∂ω0 = −Jl⁻¹(φa),  ∂r_rot/∂ω1 = Jr⁻¹(φa) + Jl⁻¹(φb),  ∂r_rot/∂ω2 = −Jr⁻¹(φb)
    ∂r_trans/∂v_i = c_i R_i with (c0, c1, c2) = (1, −2, 1); other blocks 0.

(constant angular velocity in the body frame, constant linear velocity in the world frame).
Units: σ_rot rad, σ_trans m (per frame²).

Vectors (θ, any dimension d): r = (x0 − 2 x1 + x2)/σ is linear, so it is a native
``LinearContainerFactor`` around zero — no Python on the hot path.
"""

from __future__ import annotations

import gtsam
import numpy as np

from factors.jacobians import custom_factor


def _log_and_jr_inv(R: gtsam.Rot3) -> tuple[np.ndarray, np.ndarray]:
    H = np.zeros((3, 3), order="F")
    w = gtsam.Rot3.Logmap(R, H)
    return np.asarray(w, dtype=np.float64), np.array(H)


def pose_second_difference(k0: int, k1: int, k2: int, sigma_rot: float, sigma_trans: float,
                           units=None) -> gtsam.CustomFactor:
    """Constant-velocity prior on three consecutive Pose3 variables (see module docstring).

    ``units = (key, dim, fn)``: the translation rows in units of a size variable (e.g. the
    world's scale), see :func:`factors.jacobians.custom_factor`; rotations are scale-free."""
    w = np.array([1.0 / sigma_rot] * 3 + [1.0 / sigma_trans] * 3)
    name = "pose second difference"
    def evaluate(values, jacobians):
        P0, P1, P2 = values.atPose3(k0), values.atPose3(k1), values.atPose3(k2)
        R0, R1, R2 = P0.rotation(), P1.rotation(), P2.rotation()
        fa, Jra = _log_and_jr_inv(R0.between(R1))
        fb, Jrb = _log_and_jr_inv(R1.between(R2))
        r = np.concatenate([fa - fb, P2.translation() - 2.0 * P1.translation() + P0.translation()]) * w
        if not jacobians:
            return r, None
        J = [np.zeros((6, 6)) for _ in range(3)]
        J[0][:3, :3] = -Jra.T
        J[1][:3, :3] = Jra + Jrb.T
        J[2][:3, :3] = -Jrb
        for i, (c, P) in enumerate(((1.0, P0), (-2.0, P1), (1.0, P2))):
            J[i][3:, 3:] = c * P.rotation().matrix()
        return r, [w[:, None] * Ji for Ji in J]

    if units is not None:
        units = (*units[:3], np.r_[np.zeros(3, bool), np.ones(3, bool)])
    return custom_factor([k0, k1, k2], 6, (6, 6, 6), evaluate, name, units=units)


def _sigmas(sigma, dim: int) -> np.ndarray:
    sigma = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (dim,)).copy()
    if not np.all(sigma > 0):
        raise ValueError(f"sigmas must be positive, got {sigma}")
    return sigma


def vector_second_difference(k0: int, k1: int, k2: int, sigma, dim: int) -> gtsam.LinearContainerFactor:
    """(x0 − 2x1 + x2)/σ for three vector variables of dimension ``dim`` (σ scalar or (dim,))."""
    sigma = _sigmas(sigma, dim)
    d = dim
    W = np.diag(1.0 / sigma)
    jf = gtsam.JacobianFactor(k0, W, k1, -2.0 * W, k2, W, np.zeros(d), gtsam.noiseModel.Unit.Create(d))
    lin = gtsam.Values()
    for k in (k0, k1, k2):
        lin.insert(k, np.zeros(d))
    return gtsam.LinearContainerFactor(jf, lin)


def vector_difference(k0: int, k1: int, sigma, dim: int) -> gtsam.LinearContainerFactor:
    """(x1 − x0)/σ: a first-order (constant value) prior between two vector variables."""
    sigma = _sigmas(sigma, dim)
    d = dim
    W = np.diag(1.0 / sigma)
    jf = gtsam.JacobianFactor(k0, -W, k1, W, np.zeros(d), gtsam.noiseModel.Unit.Create(d))
    lin = gtsam.Values()
    for k in (k0, k1):
        lin.insert(k, np.zeros(d))
    return gtsam.LinearContainerFactor(jf, lin)
