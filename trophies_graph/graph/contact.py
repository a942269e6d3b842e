"""Planted feet do not slide: stationary-contact factors from the session's contact probabilities.

For person h and consecutive frames (t, t+1), the foot keypoints k of the layout (ankle, heel,
toes, foot index) whose contact probability is ≥ ``threshold`` in both frames get a weight
w = min(p_t, p_t+1); the factor (``factors.displacement.DisplacementBlock``) penalises the world
displacement p_k(t+1) − p_k(t) with σ ``sigma`` m/frame. Keys: root_t, θ_t, root_t+1, θ_t+1, β.
Keypoints are posed by forward kinematics (both frames in one kernel call) with exact Jacobians.

Scale: a "stay still" prior in metres would favour a smaller world (every residual displacement
shrinks with it; measured on static4: TE 0.95 → 2.0 cm). The displacement is therefore measured
in body sizes, d · L₀ / L(β) with L(β) the rest distance from the pelvis to the head joint (L₀ at
β = 0, so σ is in metres for the mean body): scaling the whole scene and the body together leaves
it unchanged. ∂/∂β = (L₀/L)·∂d/∂β − d·(L₀/L²)·∂L/∂β.
"""

from __future__ import annotations

import numpy as np

from factors.displacement import DisplacementBlock
from trophies_graph.body.kinematics import prepare_body

_FOOT = ("ankle", "heel", "big_toe", "small_toe", "foot_index")


def foot_keypoints(names) -> np.ndarray:
    """Indices of the foot keypoints (ankles, heels, toes, foot index) among ``names``."""
    return np.array([k for k, n in enumerate(names)
                     if n.startswith(("left_", "right_")) and n.split("_", 1)[1] in _FOOT], dtype=np.int64)


class _PairEvaluator:
    """Displacement of the selected keypoints between two frames, with Jacobians."""

    def __init__(self, model, layout, keys, active, idx):
        self.model, self.layout, self.keys, self.active, self.idx = model, layout, keys, active, idx
        self.n_theta = 3 * (len(model.joint_names) - 1)
        self.head = list(model.joint_names).index("head")
        self.L0 = self._size(np.zeros(model.n_betas))[0]

    def _size(self, betas):
        """Body size L(β) (m) and ∂L/∂β (B,): rest distance pelvis (origin) → head joint."""
        J, dJ = self.model.rest_joints(betas)
        v = J[self.head]
        L = float(np.linalg.norm(v))
        return L, v @ dJ[self.head] / L

    def __call__(self, values, jacobians):
        x0, q0, x1, q1, b = self.keys
        roots = np.stack([values.atPose3(x0).matrix(), values.atPose3(x1).matrix()])
        thetas = np.zeros((2, self.n_theta))
        thetas[0, self.active] = values.atVector(q0)
        thetas[1, self.active] = values.atVector(q1)
        beta = values.atVector(b)
        fk = prepare_body(self.model, self.layout, beta).forward_kinematics(roots, thetas, jacobians)
        p = fk.points[:, self.idx]
        L, dL = self._size(beta)
        s = self.L0 / L
        d = (p[1] - p[0]) * s
        if not jacobians:
            return d, None
        A, B, M = len(self.active), fk.d_beta.shape[-1], len(self.idx)
        J = np.empty((M, 3, 12 + 2 * A + B))
        J[..., :6] = -fk.d_root[0, self.idx]
        J[..., 6:6 + A] = -fk.d_theta[0, self.idx][..., self.active]
        J[..., 6 + A:12 + A] = fk.d_root[1, self.idx]
        J[..., 12 + A:12 + 2 * A] = fk.d_theta[1, self.idx][..., self.active]
        J[..., :12 + 2 * A] *= s
        J[..., 12 + 2 * A:] = s * (fk.d_beta[1, self.idx] - fk.d_beta[0, self.idx]) - (d / L)[..., None] * dL
        return d, J


def stationary_contact_blocks(session, model, h, frames, active, keys_of, B, threshold=0.5, sigma=0.005):
    """One :class:`DisplacementBlock` per pair of consecutive frames with a planted foot.

    ``keys_of(t)`` → (root key, θ key, shape key) of person ``h`` in frame t."""
    if session.contact is None:
        return []
    idx = foot_keypoints(session.keypoint_names)
    if len(idx) == 0:
        return []
    p = np.nan_to_num(session.contact[:, h][:, idx], nan=0.0)  # (T, M)
    blocks = []
    A = len(active)
    for t0, t1 in zip(frames[:-1], frames[1:]):
        if t1 != t0 + 1:
            continue
        w = np.where((p[t0] >= threshold) & (p[t1] >= threshold), np.minimum(p[t0], p[t1]), 0.0)
        if not np.any(w > 0):
            continue
        x0, q0, b = keys_of(int(t0))
        x1, q1, _ = keys_of(int(t1))
        keys = [x0, q0, x1, q1, b]
        ev = _PairEvaluator(model, session.layout, keys, active, idx)
        blocks.append(DisplacementBlock(keys, [6, A, 6, A, B], ev, w, sigma,
                                        name=f"stationary contact person {h} frames {t0}-{t1}"))
    return blocks
