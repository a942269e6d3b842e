"""A head-mounted camera tied rigidly to its wearer's head.

Variables: the wearer's root pose X (Pose3), reduced joint rotations θ (the ``active`` entries of
3(J−1)), shape β (B), the camera pose C (Pose3, camera → world) in that frame, and the
head-to-camera offset E (Pose3, camera → head joint frame), one per camera, estimated once for the
whole session. The head frame G = (R_h, c_h) is the posed world transform of the model's head
joint (``trophies_graph.body.kinematics``). Residual (6, gtsam's [ω, v] order)::

    r = Log(E⁻¹ · G⁻¹ · C) ⊘ [σ_rot ×3, σ_trans ×3]

zero when the camera sits at the offset E in the head frame. Right perturbations (M = E⁻¹G⁻¹C,
D = G⁻¹C, Jr⁻¹ = ``Pose3.LogmapDerivative(M)``)::

    ∂r/∂δC = Jr⁻¹,   ∂r/∂δG = −Jr⁻¹ · Ad(D⁻¹),   ∂r/∂δE = −Jr⁻¹ · Ad(M⁻¹)

and the head frame's right perturbation δG = [ω_h, v_h] from the body's variables: the world
rotation increment φ of the head (R_h → Exp(φ)·R_h) is R_0·ω for the root's right perturbation
[ω, v] and R_p(j)·J_l(θ_j)·δθ_j for each joint j on the chain root → head (p(j) its parent);
ω_h = R_hᵀ·φ, v_h = R_hᵀ·δc_h with ∂c_h/∂(X, θ, β) the kinematics' joint-centre Jacobians
(the shape moves the head's centre, not its rotation).

Units: σ_rot rad; σ_trans in world units (``units`` rescales the translation rows by the world's
scale, see :func:`factors.jacobians.custom_factor`). Bad input raises
:class:`factors.jacobians.FactorShapeError`.
"""

from __future__ import annotations

import gtsam
import numpy as np

from factors.jacobians import FactorShapeError, custom_factor, positive_sigma


def _left_jacobian(w: np.ndarray) -> np.ndarray:
    """SO(3) left Jacobian J_l(w) = J_r(w)ᵀ (Exp(w + δ) ≈ Exp(J_l δ)·Exp(w))."""
    return np.asarray(gtsam.Rot3.ExpmapDerivative(np.asarray(w, dtype=np.float64))).T


def head_chain(parents, head: int) -> list[int]:
    """Joints on the chain from the root's first child down to ``head`` (root excluded)."""
    chain, j = [], int(head)
    while j > 0:
        chain.append(j)
        j = int(parents[j])
    return chain[::-1]


class HeadCameraFactor:
    """r = Log(E⁻¹ G_head⁻¹ C) of one (wearer, frame) (module docstring).

    ``keys`` = (root, θ, β, camera, offset) with θ the reduced vector of the ``active`` entries;
    ``kernel(betas)`` returns the body kernel of the ``"joints"`` layout (a
    :class:`trophies_graph.body.kinematics.BodyKernel`), ``head`` the head joint's index.
    """

    def __init__(self, keys, kernel, head: int, parents, active, n_theta: int, sigma_rot: float,
                 sigma_trans: float, name: str = "head camera"):
        if len(keys) != 5:
            raise FactorShapeError(f"{name}: keys must be (root, theta, betas, camera, offset), got {len(keys)}")
        self.keys = [int(k) for k in keys]
        self.kernel, self.head, self.name = kernel, int(head), name
        self.active = np.asarray(active, dtype=np.int64)
        self.n_theta = int(n_theta)
        self.chain = head_chain(parents, head)
        self.parents = np.asarray(parents, dtype=np.int64)
        self.inv_sigma = 1.0 / np.r_[np.full(3, positive_sigma(sigma_rot, "sigma_rot", name)),
                                     np.full(3, positive_sigma(sigma_trans, "sigma_trans", name))]

    def dims(self, n_betas: int) -> list[int]:
        return [6, len(self.active), int(n_betas), 6, 6]

    def head_pose(self, values: gtsam.Values, jacobians: bool):
        """G (Pose3) and ∂[ω_h, v_h]/∂(root 6, θ A, β B) (6 × (6+A+B)) or None."""
        x, q, b = self.keys[:3]
        theta = np.zeros((1, self.n_theta))
        theta[0, self.active] = values.atVector(q)
        X = values.atPose3(x).matrix()
        fk = self.kernel(values.atVector(b)).forward_kinematics(X[None], theta, jacobians)
        h = self.head
        Rh, ch = fk.rotations[0, h], fk.joints[0, h]
        G = gtsam.Pose3(gtsam.Rot3(Rh), ch)
        if not jacobians:
            return G, None
        A, B = len(self.active), fk.d_beta.shape[-1]
        phi = np.zeros((3, 6 + self.n_theta))  # world rotation increment per (root, full θ)
        phi[:, :3] = X[:3, :3]
        for j in self.chain:
            Rp = fk.rotations[0, self.parents[j]]
            phi[:, 6 + 3 * (j - 1):6 + 3 * j] = Rp @ _left_jacobian(theta[0, 3 * (j - 1):3 * j])
        J = np.zeros((6, 6 + A + B))
        J[:3, :6] = Rh.T @ phi[:, :6]
        J[:3, 6:6 + A] = Rh.T @ phi[:, 6:][:, self.active]
        J[3:, :6] = Rh.T @ fk.d_root[0, h]
        J[3:, 6:6 + A] = Rh.T @ fk.d_theta[0, h][:, self.active]
        J[3:, 6 + A:] = Rh.T @ fk.d_beta[0, h]
        return G, J

    def evaluate(self, values: gtsam.Values, jacobians: bool):
        G, dG = self.head_pose(values, jacobians)
        C = values.atPose3(self.keys[3])
        E = values.atPose3(self.keys[4])
        D = G.between(C)
        M = E.between(D)
        r = np.asarray(gtsam.Pose3.Logmap(M), dtype=np.float64) * self.inv_sigma
        if not jacobians:
            return r, None
        Jinv = np.asarray(gtsam.Pose3.LogmapDerivative(M))
        W = self.inv_sigma[:, None]
        JG = -W * (Jinv @ D.inverse().AdjointMap())
        body = JG @ dG
        A = len(self.active)
        return r, [body[:, :6], body[:, 6:6 + A], body[:, 6 + A:], W * Jinv,
                   -W * (Jinv @ M.inverse().AdjointMap())]

    def factor(self, n_betas: int, units=None) -> gtsam.CustomFactor:
        """The CustomFactor; ``units`` (see ``custom_factor``) applies to the translation rows."""
        if units is not None:
            units = (*units[:3], np.r_[np.zeros(3, bool), np.ones(3, bool)])
        return custom_factor(self.keys, 6, self.dims(n_betas), self.evaluate, self.name, units=units)


def mean_offset(head_poses, camera_poses) -> np.ndarray:
    """Initial offset E (4,4): the chordal mean over frames of G_t⁻¹·C_t (head (T,4,4), camera
    (T,4,4) camera → world); rotation projected back onto SO(3) by SVD."""
    G = np.asarray(head_poses, dtype=np.float64)
    C = np.asarray(camera_poses, dtype=np.float64)
    if G.shape != C.shape or G.ndim != 3 or G.shape[1:] != (4, 4) or len(G) == 0:
        raise FactorShapeError(f"mean_offset: head poses {G.shape} and camera poses {C.shape} must both be (T,4,4), T ≥ 1")
    D = np.linalg.inv(G) @ C
    U, _, Vt = np.linalg.svd(D[:, :3, :3].mean(0))
    E = np.eye(4)
    E[:3, :3] = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    E[:3, 3] = np.median(D[:, :3, 3], axis=0)
    return E


__all__ = ["HeadCameraFactor", "head_chain", "mean_offset"]
