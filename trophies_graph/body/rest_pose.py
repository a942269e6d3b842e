"""Rest-pose conventions of θ: the T-pose of SMPL-family regressors and a model's own rest.

θ_j is a joint's rotation relative to the model's *rest* pose, so the same θ strikes different
postures on models whose rest poses differ: the built-in body (and SMPL) rest in a T-pose, Anny in
an A-pose (upper arms ≈ 46° lower). A body regressor (HMR2, TRAM, …) and the synthetic motion
speak the T-pose convention of the built-in body; :func:`to_model_theta` carries such θ over to a
model with rest alignment ``A`` (:func:`arm_rest_alignment`), :func:`to_reference_theta` back.

With G_j the world rotation of joint j, the model's joint frame is G_j·A_j (its rest bone then
points where the reference bone points), so R_j = A_parentᵀ · R_ref,j · A_j. Rotation matrices
(3×3), axis-angle θ (…, 69) rad, canonical frame (+y up, +z forward, +x left).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from trophies_graph.body.builtin import BuiltinBody
from trophies_graph.body.model import SMPL24_JOINTS, SMPL24_PARENTS

_J = {n: i for i, n in enumerate(SMPL24_JOINTS)}
_SIDES = ("left", "right")

#: Arm joints whose rest bone direction differs between models (Anny's A-pose against the
#: T-pose): joint → the child joint its bone points to.
ARM_BONES: dict[str, str] = {
    f"{side}_{a}": f"{side}_{b}" for side in _SIDES
    for a, b in (("shoulder", "elbow"), ("elbow", "wrist"), ("wrist", "hand"))
}


def _normalize(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _min_rotation(a, b) -> np.ndarray:
    """The smallest rotation (3×3) taking direction ``a`` onto direction ``b``."""
    a, b = _normalize(np.asarray(a, float)), _normalize(np.asarray(b, float))
    axis = np.cross(a, b)
    ang = np.arctan2(np.linalg.norm(axis), a @ b)
    if ang < 1e-9:
        return np.eye(3)
    if np.pi - ang < 1e-9:  # opposite: any perpendicular axis
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
    return Rotation.from_rotvec(_normalize(axis) * ang).as_matrix()


_REF_JOINTS: list = []


def _reference_rest_joints() -> np.ndarray:
    """Rest joints (24, 3) of the built-in body at β = 0 (the T-pose reference)."""
    if not _REF_JOINTS:
        m = BuiltinBody()
        _REF_JOINTS.append(m.rest_joints(np.zeros(m.n_betas))[0])
    return _REF_JOINTS[0]


def arm_rest_alignment(model, betas) -> np.ndarray:
    """(24, 3, 3) per joint j the rest rotation A_j taking ``model``'s rest bone of j onto the
    built-in body's T-pose bone (the convention the motion is written in; SMPL's rest pose).

    Only the arm joints of :data:`ARM_BONES` get a rotation (Anny rests in an A-pose: its upper
    arms hang ≈ 46° lower); every other A_j is the identity, and all are exactly the identity
    for a model whose rest arms point like the built-in body's (the built-in body itself, any β).
    """
    J, _ = model.rest_joints(betas)
    ref = _reference_rest_joints()
    A = np.tile(np.eye(3), (len(SMPL24_JOINTS), 1, 1))
    for joint, child in ARM_BONES.items():
        j, c = _J[joint], _J[child]
        A[j] = _min_rotation(J[c] - J[j], ref[c] - ref[j])
    return A


def to_model_theta(theta_ref, A) -> np.ndarray:
    """θ (…, 69) of a model with rest alignment ``A`` (:func:`arm_rest_alignment`) that poses
    its bones like ``theta_ref`` (…, 69) poses the reference T-pose body:
    R_j = A_parentᵀ · R_ref,j · A_j."""
    return _conjugate(theta_ref, A, inverse=False)


def to_reference_theta(theta, A) -> np.ndarray:
    """Inverse of :func:`to_model_theta`: R_ref,j = A_parent · R_j · A_jᵀ."""
    return _conjugate(theta, A, inverse=True)


def _conjugate(theta, A, inverse: bool) -> np.ndarray:
    theta = np.asarray(theta, dtype=float)
    moved = [j for j in range(1, len(SMPL24_JOINTS))
             if not (np.array_equal(A[j], np.eye(3)) and np.array_equal(A[SMPL24_PARENTS[j]], np.eye(3)))]
    if not moved:
        return theta.copy()
    out = theta.reshape(theta.shape[:-1] + (23, 3)).copy()
    finite = np.isfinite(out).all(-1)
    for j in moved:
        Ap, Aj = A[SMPL24_PARENTS[j]], A[j]
        ok = finite[..., j - 1].reshape(-1)
        v = out[..., j - 1, :].reshape(-1, 3)
        R = Rotation.from_rotvec(np.where(ok[:, None], v, 0.0)).as_matrix()
        R = Ap @ R @ Aj.T if inverse else Ap.T @ R @ Aj
        w = Rotation.from_matrix(R).as_rotvec()
        out[..., j - 1, :] = np.where(ok[:, None], w, np.nan).reshape(out.shape[:-2] + (3,))
    return out.reshape(theta.shape)


__all__ = ["ARM_BONES", "arm_rest_alignment", "to_model_theta", "to_reference_theta"]
