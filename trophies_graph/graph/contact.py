"""Planted feet do not slide: stationary-contact factors from the session's contact probabilities.

For person h and consecutive frames (t, t+1), the foot keypoints k of the layout (ankle, heel,
toes, foot index) whose contact probability is ≥ ``threshold`` in both frames get a weight
w = min(p_t, p_t+1); the factor (``factors.displacement.DisplacementBlock``) penalises the world
displacement p_k(t+1) − p_k(t) with σ ``sigma`` m/frame. Keys: root_t, θ_t, root_t+1, θ_t+1, β.
Keypoints are posed by forward kinematics (both frames in one kernel call) with exact Jacobians.

Scale: a "stay still" prior in metres would favour a smaller world (every residual displacement
shrinks with it; docs/DECISIONS.md). The builder therefore measures such
residuals in units of the world's scale (``units`` of :func:`factors.jacobians.custom_factor`):
with a rig calibration, in body sizes (:class:`BodySize`: d · L₀ / L(β), L(β) the rest distance
pelvis → head joint, L₀ at β = 0, so σ is in metres for the mean body); in the uncalibrated
setting, in the scale of the camera source's Sim(3) (:func:`source_units`) — body sizes there
would let a weakly observed body grow to shrink its residuals (measured on ego4).
"""

from __future__ import annotations

import numpy as np

from factors.displacement import DisplacementBlock
from trophies_graph.body.layouts import LAYOUTS, foot_keypoints
from trophies_graph.graph.projector import WorldPoints


class BodySize:
    """u(β) = L₀ / L(β) and ∂u/∂β: metres → body sizes of the mean body (L(β) the rest distance
    pelvis → head joint, L₀ = L(0)); multiply a metric residual by u to make it scale-free."""

    def __init__(self, model):
        self.model = model
        self.head = list(model.joint_names).index("head")
        self.L0 = self.length(np.zeros(model.n_betas))[0]

    def length(self, betas):
        J, dJ = self.model.rest_joints(np.asarray(betas, dtype=np.float64))
        v = J[self.head]
        L = float(np.linalg.norm(v))
        return L, v @ dJ[self.head] / L

    def __call__(self, betas):
        L, dL = self.length(betas)
        return self.L0 / L, -self.L0 / L ** 2 * dL

    def units(self, key: int):
        """``units`` for :func:`factors.jacobians.custom_factor`: body sizes of the β ``key``."""
        return (key, self.model.n_betas, lambda values: self(values.atVector(key)))


def source_units(key: int, s0: float):
    """``units`` for :func:`factors.jacobians.custom_factor`: metres of a world whose scale is
    the Similarity3 ``key`` (a source → world map): u = s₀ / s, ∂u/∂ξ = [0₆, −u] (right
    perturbation, ξ = [ω, v, log s]). Scaling the world (cameras, people, s) leaves u·r fixed."""

    def fn(values):
        u = s0 / values.atSimilarity3(key).scale()
        return u, np.r_[np.zeros(6), -u]

    return (key, 7, fn)


def pair_displacement(points: WorldPoints):
    """Evaluator of the planted feet between two frames: d = p₁ − p₀ (M, 3) of ``points`` (keys
    root₀, θ₀, root₁, θ₁, β), with ∂d/∂[root₀, θ₀, root₁, θ₁, β] (M, 3, 12 + 2A + B)."""
    n = 6 + points.vars.A

    def evaluate(values, jacobians):
        p, J = points(values, jacobians)
        d = p[1] - p[0]
        if J is None:
            return d, None
        return d, np.concatenate([-J[0, ..., :n], J[1, ..., :n], J[1, ..., n:] - J[0, ..., n:]], axis=-1)
    return evaluate


def stationary_weights(p0, p1, threshold: float = 0.5) -> np.ndarray:
    """Weights (M,) of the foot keypoints planted in two consecutive frames: min(p_t, p_t+1) where
    both contact probabilities (M,) are ≥ ``threshold`` (NaN = unknown = not planted), else 0."""
    p0, p1 = np.nan_to_num(np.asarray(p0, dtype=np.float64)), np.nan_to_num(np.asarray(p1, dtype=np.float64))
    return np.where((p0 >= threshold) & (p1 >= threshold), np.minimum(p0, p1), 0.0)


def stationary_contact_block(model, layout: str, h: int, t0: int, keys, active, B: int, weights, sigma=0.005,
                             evaluator=None):
    """The :class:`DisplacementBlock` of person h's planted feet between frames t0 and t0 + 1
    (``keys`` = root_t0, θ_t0, root_t0+1, θ_t0+1, β; ``weights`` (M,) of the layout's foot
    keypoints, :func:`stationary_weights`), or None when no foot is planted in both.
    ``evaluator``: the displacements' geometry when not forward kinematics of both frames (the
    online estimator's, with frame t0 held)."""
    w = np.asarray(weights, dtype=np.float64)
    if not np.any(w > 0):
        return None
    idx = foot_keypoints(LAYOUTS.get(layout) or ())
    ev = evaluator or pair_displacement(WorldPoints(model, layout, keys, active, idx))
    return DisplacementBlock(list(keys), [6, len(active), 6, len(active), B], ev, w, sigma,
                             name=f"stationary contact person {h} frames {t0}-{t0 + 1}")


def stationary_contact_blocks(session, model, h, frames, active, keys_of, B, threshold=0.5, sigma=0.005):
    """One :class:`DisplacementBlock` per pair of consecutive frames with a planted foot
    (:func:`stationary_contact_block`; displacement in metres; the caller chooses the ``units``
    of its factor).

    ``keys_of(t)`` → (root key, θ key, shape key) of person ``h`` in frame t."""
    if session.contact is None:
        return []
    idx = foot_keypoints(session.keypoint_names)
    if len(idx) == 0:
        return []
    p = session.contact[:, h][:, idx]  # (T, M)
    blocks = []
    for t0, t1 in zip(frames[:-1], frames[1:]):
        if t1 != t0 + 1:
            continue
        x0, q0, b = keys_of(int(t0))
        x1, q1, _ = keys_of(int(t1))
        block = stationary_contact_block(model, session.layout, h, int(t0), [x0, q0, x1, q1, b], active, B,
                                         stationary_weights(p[t0], p[t1], threshold), sigma)
        if block is not None:
            blocks.append(block)
    return blocks
