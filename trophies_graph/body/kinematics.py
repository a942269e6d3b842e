"""Forward kinematics of a body model with exact Jacobians (numba kernels).

Frames and shapes (T frames, J joints, K keypoints of a layout, B shape parameters, metres):

- ``w_T_root`` (T,4,4): canonical root frame → world (the posed root joint sits at its origin).
- ``theta`` (T, 3(J−1)): axis-angle (rad) of every non-root joint j in its parent's frame,
  joint j at columns ``3(j−1):3j``.
- ``betas`` (B,): shape, shared by all frames.

Posed world transform of joint j, with rest joints J(β) from ``model.rest_joints``::

    G_0 = w_T_root,   G_j = G_p · [Exp(θ_j) | J_j(β) − J_p(β)],  p = parent(j)
    R_j = R_p Exp(θ_j),   c_j = c_p + R_p (J_j − J_p)          (c_j: world joint centre)

(the root joint sits at the origin of w_T_root by definition; only bone vectors J_j − J_p
enter, so a model whose J_0(β) is not exactly 0 is still posed consistently).

Keypoints are weighted sums of rigid attachments (``model.keypoints(layout)``):
``p_k = Σ_a w_a p_a``, ``p_a = R_{j_a} o_a(β) + c_{j_a}``.

Jacobians (a point p_a attached below joint j means j is j_a or one of its ancestors):

- joint j ≥ 1: ``∂p_a/∂θ_j = −[p_a − c_j]× · R_p · J_l(θ_j)`` (``Exp(θ+δ) ≈ Exp(J_l δ) Exp(θ)``
  rotates the subtree about c_j by the world vector R_p J_l δ), 0 for points outside the subtree;
- root, right perturbation ``w_T_root·Exp([ω, v])``: ``∂p/∂ω = −R_0 [q]× = −[p − c_0]× R_0``,
  ``∂p/∂v = R_0`` with q = R_0ᵀ(p − c_0) the point in the root frame;
- shape: ``∂c_j/∂β = ∂c_p/∂β + R_p (∂J_j/∂β − ∂J_p/∂β)``, ``∂p_a/∂β = ∂c_{j_a}/∂β + R_{j_a} ∂o_a/∂β``.

The hot path is one numba kernel per call (no Python loop over joints or frames); the
model-dependent constants are prepared once per (model, layout, β) by :func:`prepare_body`.
"""

from __future__ import annotations

import math
import weakref
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from numba import njit

from trophies_graph.body.model import BodyModel, check_parents
from trophies_graph.errors import InputError, check_array
from trophies_graph.geometry import ORTHO_TOL, check_poses, exp_jl_kernel, pose_code_kernel

# ---------------------------------------------------------------------------------- kernels


@njit(cache=True, error_model="numpy")
def fk_frame_kernel(root, theta, parents, rel, drel, att_kp, att_joint, att_w, att_off, att_doff,
                    ch_ptr, ch_joint, ch_slot, Rw, cw, M, dcw, P, dR, blocks, dB, jac):
    """Forward kinematics of one frame into preallocated arrays (no allocation, no checks).

    In: root (4,4), theta (3(J−1),), the constants of :class:`BodyKernel`.
    Out: Rw (J,3,3) world joint rotations, cw (J,3) world joint centres, P (K,3) keypoints; with
    ``jac`` also the scratch M (J,3,3) = R_p J_l(θ_j) and dcw (J,3,B) = ∂c_j/∂β, and the
    Jacobians dR (K,3,6) = ∂p_k/∂ξ_root, dB (K,3,B) = ∂p_k/∂β and blocks (nnz,3,3): the non-zero
    3×3 blocks ∂p_k/∂θ_j, block s belonging to keypoint k for kb_ptr[k] ≤ s < kb_ptr[k+1] and to
    joint kb_joint[s] (see :class:`BodyKernel`).
    """
    J = parents.shape[0]
    B = drel.shape[2]
    K = P.shape[0]
    Rl = np.empty((3, 3))
    Jl = np.empty((3, 3))
    for i in range(3):
        cw[0, i] = root[i, 3]
        for m in range(3):
            Rw[0, i, m] = root[i, m]
    if jac:
        for i in range(3):
            for b in range(B):
                dcw[0, i, b] = 0.0
    for j in range(1, J):
        p = parents[j]
        o = 3 * (j - 1)
        exp_jl_kernel(theta[o], theta[o + 1], theta[o + 2], Rl, Jl)
        for i in range(3):
            r0, r1, r2 = Rw[p, i, 0], Rw[p, i, 1], Rw[p, i, 2]
            for m in range(3):
                Rw[j, i, m] = r0 * Rl[0, m] + r1 * Rl[1, m] + r2 * Rl[2, m]
            cw[j, i] = cw[p, i] + r0 * rel[j, 0] + r1 * rel[j, 1] + r2 * rel[j, 2]
            if jac:
                for m in range(3):
                    M[j, i, m] = r0 * Jl[0, m] + r1 * Jl[1, m] + r2 * Jl[2, m]
                for b in range(B):
                    dcw[j, i, b] = dcw[p, i, b] + r0 * drel[j, 0, b] + r1 * drel[j, 1, b] + r2 * drel[j, 2, b]
    P[:, :] = 0.0
    if jac:
        blocks[:, :, :] = 0.0
        dB[:, :, :] = 0.0
    for a in range(att_kp.shape[0]):
        k = att_kp[a]
        j = att_joint[a]
        w = att_w[a]
        ox, oy, oz = att_off[a, 0], att_off[a, 1], att_off[a, 2]
        px = Rw[j, 0, 0] * ox + Rw[j, 0, 1] * oy + Rw[j, 0, 2] * oz + cw[j, 0]
        py = Rw[j, 1, 0] * ox + Rw[j, 1, 1] * oy + Rw[j, 1, 2] * oz + cw[j, 1]
        pz = Rw[j, 2, 0] * ox + Rw[j, 2, 1] * oy + Rw[j, 2, 2] * oz + cw[j, 2]
        P[k, 0] += w * px
        P[k, 1] += w * py
        P[k, 2] += w * pz
        if not jac:
            continue
        for i in range(3):
            ri0, ri1, ri2 = Rw[j, i, 0], Rw[j, i, 1], Rw[j, i, 2]
            for b in range(B):
                dB[k, i, b] += w * (dcw[j, i, b] + ri0 * att_doff[a, 0, b] + ri1 * att_doff[a, 1, b]
                                    + ri2 * att_doff[a, 2, b])
        for c in range(ch_ptr[a], ch_ptr[a + 1]):
            i = ch_joint[c]
            s = ch_slot[c]
            dx, dy, dz = px - cw[i, 0], py - cw[i, 1], pz - cw[i, 2]
            for m in range(3):  # column m of −[p_a − c_i]× M_i = M_i[:, m] × (p_a − c_i)
                mx, my, mz = M[i, 0, m], M[i, 1, m], M[i, 2, m]
                blocks[s, 0, m] += w * (my * dz - mz * dy)
                blocks[s, 1, m] += w * (mz * dx - mx * dz)
                blocks[s, 2, m] += w * (mx * dy - my * dx)
    if jac:
        for k in range(K):
            dx, dy, dz = P[k, 0] - cw[0, 0], P[k, 1] - cw[0, 1], P[k, 2] - cw[0, 2]
            for m in range(3):  # [−[p − c_0]× R_0 | R_0]
                mx, my, mz = Rw[0, 0, m], Rw[0, 1, m], Rw[0, 2, m]
                dR[k, 0, m] = my * dz - mz * dy
                dR[k, 1, m] = mz * dx - mx * dz
                dR[k, 2, m] = mx * dy - my * dx
                dR[k, 0, 3 + m] = mx
                dR[k, 1, 3 + m] = my
                dR[k, 2, 3 + m] = mz


@njit(cache=True)
def unpack_constants(ints, floats):
    """Views of the packed constants of a :class:`BodyKernel`, in ``fk_frame_kernel`` order,
    then kb_ptr and kb_joint."""
    J, K, A, B, NC, NNZ = ints[0], ints[1], ints[2], ints[3], ints[4], ints[5]
    o = 6
    parents = ints[o:o + J]
    o += J
    att_kp = ints[o:o + A]
    o += A
    att_joint = ints[o:o + A]
    o += A
    ch_ptr = ints[o:o + A + 1]
    o += A + 1
    ch_joint = ints[o:o + NC]
    o += NC
    ch_slot = ints[o:o + NC]
    o += NC
    kb_ptr = ints[o:o + K + 1]
    o += K + 1
    kb_joint = ints[o:o + NNZ]
    f = 0
    rel = floats[f:f + 3 * J].reshape((J, 3))
    f += 3 * J
    drel = floats[f:f + 3 * J * B].reshape((J, 3, B))
    f += 3 * J * B
    att_w = floats[f:f + A]
    f += A
    att_off = floats[f:f + 3 * A].reshape((A, 3))
    f += 3 * A
    att_doff = floats[f:f + 3 * A * B].reshape((A, 3, B))
    return (parents, rel, drel, att_kp, att_joint, att_w, att_off, att_doff, ch_ptr, ch_joint,
            ch_slot, kb_ptr, kb_joint)


@njit(cache=True, error_model="numpy")
def _fk_batch(roots, thetas, ints, floats, points, joints, rotations, d_root, d_theta, d_beta, jac):
    (parents, rel, drel, att_kp, att_joint, att_w, att_off, att_doff, ch_ptr, ch_joint, ch_slot,
     kb_ptr, kb_joint) = unpack_constants(ints, floats)
    T = roots.shape[0]
    J = parents.shape[0]
    K = points.shape[1]
    B = drel.shape[2]
    M = np.empty((J, 3, 3))
    dcw = np.empty((J, 3, B))
    blocks = np.empty((kb_joint.shape[0], 3, 3))
    sR = np.empty((K, 3, 6))  # scratch when no Jacobians are written
    sB = np.empty((K, 3, B))
    for t in range(T):
        if not jac:
            fk_frame_kernel(roots[t], thetas[t], parents, rel, drel, att_kp, att_joint, att_w, att_off,
                            att_doff, ch_ptr, ch_joint, ch_slot, rotations[t], joints[t], M, dcw,
                            points[t], sR, blocks, sB, False)
            continue
        fk_frame_kernel(roots[t], thetas[t], parents, rel, drel, att_kp, att_joint, att_w, att_off,
                        att_doff, ch_ptr, ch_joint, ch_slot, rotations[t], joints[t], M, dcw,
                        points[t], d_root[t], blocks, d_beta[t], True)
        d_theta[t] = 0.0
        for k in range(K):
            for s in range(kb_ptr[k], kb_ptr[k + 1]):
                o = 3 * (kb_joint[s] - 1)
                for i in range(3):
                    for m in range(3):
                        d_theta[t, k, i, o + m] = blocks[s, i, m]


@njit(cache=True)
def first_bad_input(roots, thetas, tol):
    """Fast scan of (T,4,4) root poses and (T,n) thetas: 0 if valid, else an error code (the
    Python wrapper then re-checks the slow way to name the input)."""
    for t in range(roots.shape[0]):
        if pose_code_kernel(roots[t], tol):
            return 1
        for n in range(thetas.shape[1]):
            if not math.isfinite(thetas[t, n]):
                return 2
    return 0


# ---------------------------------------------------------------------------------- results


@dataclass
class Kinematics:
    """Posed body for T frames (world frame, metres); Jacobians are None unless requested.

    points (T,K,3) keypoints of the layout, joints (T,J,3) joint centres, rotations (T,J,3,3)
    world rotation of each joint frame; d_root (T,K,3,6) ∂points/∂ξ_root ([ω, v], right
    perturbation of w_T_root), d_theta (T,K,3,3(J−1)), d_beta (T,K,3,B). ``names`` (K,) are the
    keypoint names of the layout.
    """

    points: np.ndarray
    joints: np.ndarray
    rotations: np.ndarray
    d_root: np.ndarray | None = None
    d_theta: np.ndarray | None = None
    d_beta: np.ndarray | None = None
    names: tuple[str, ...] = ()


# ---------------------------------------------------------------------------------- prepared


class BodyKernel:
    """The constant arrays of one (model, layout, β), ready for the numba kernels.

    Build with :func:`prepare_body` (cached). Attributes (all C-contiguous, read-only):
    ``parents`` (J,), ``rel`` (J,3) rest bone vectors J_j − J_p (row 0 zero), ``drel`` (J,3,B);
    attachments ``att_kp, att_joint, att_w`` (A,), ``att_off`` (A,3) o_a(β), ``att_doff`` (A,3,B);
    per attachment the chain of joints ≥ 1 from its joint up to the root, CSR ``ch_ptr`` (A+1,),
    ``ch_joint``, ``ch_slot`` (index of that joint's block in the keypoint's block list); per
    keypoint the joints ≥ 1 that move it, CSR ``kb_ptr`` (K+1,), ``kb_joint`` (nnz,): the
    sparsity of ∂p/∂θ. ``ints`` / ``floats`` pack all of these for the kernels
    (:func:`unpack_constants`).
    """

    def __init__(self, model: BodyModel, layout: str, betas):
        if not isinstance(model, BodyModel):
            raise InputError(f"body model: expected a BodyModel, got {type(model).__name__}")
        if not isinstance(layout, str):
            raise InputError(f"keypoint layout: expected a name (str), got {type(layout).__name__}")
        b = model.check_betas(betas).copy()
        kmap = model.keypoints(layout)
        parents = check_parents(model.parents, model.joint_names)
        J, B = len(parents), model.n_betas
        Jr, dJ = model.rest_joints(b)
        Jr = check_array(Jr, f"{model.name} rest joints J(β)", (J, 3))
        dJ = check_array(dJ, f"{model.name} rest-joint derivative ∂J/∂β", (J, 3, B))
        off, doff = model.keypoint_offsets(kmap, b)
        A = len(kmap.kp)
        off = check_array(off, f"{model.name} keypoint offsets ({layout})", (A, 3))
        doff = check_array(doff, f"{model.name} keypoint offset derivative ({layout})", (A, 3, B))
        rel = Jr - Jr[parents]
        drel = dJ - dJ[parents]
        rel[0] = 0.0
        drel[0] = 0.0
        K = kmap.n_keypoints
        att_joint = np.asarray(kmap.joint, dtype=np.int64)
        att_kp = np.asarray(kmap.kp, dtype=np.int64)

        def chain(j):
            out = []
            while j > 0:
                out.append(int(j))
                j = parents[j]
            return out

        chains = [chain(att_joint[a]) for a in range(A)]
        # per keypoint, the joints ≥ 1 that move it (union of its attachments' chains)
        kb = [sorted({i for a in np.flatnonzero(att_kp == k) for i in chains[a]}) for k in range(K)]
        kb_ptr = np.cumsum([0] + [len(x) for x in kb])
        slot = {(k, i): int(kb_ptr[k]) + n for k in range(K) for n, i in enumerate(kb[k])}

        def ro(x, dtype=np.float64):
            x = np.ascontiguousarray(x, dtype=dtype)
            x.setflags(write=False)
            return x

        def ivec(x):
            return ro(np.array(x, dtype=np.int64).reshape(-1), np.int64)

        self.model, self.layout, self.betas, self.names = model, layout, ro(b), tuple(kmap.names)
        self.n_joints, self.n_keypoints, self.n_betas, self.n_theta = J, K, B, 3 * (J - 1)
        self.parents = ro(parents, np.int64)
        self.rel, self.drel = ro(rel), ro(drel)
        self.att_kp, self.att_joint = ro(att_kp, np.int64), ro(att_joint, np.int64)
        self.att_w, self.att_off, self.att_doff = ro(kmap.weight), ro(off), ro(doff)
        self.ch_ptr = ivec(np.cumsum([0] + [len(c) for c in chains]))
        self.ch_joint = ivec([i for c in chains for i in c])
        self.ch_slot = ivec([slot[(int(att_kp[a]), i)] for a in range(A) for i in chains[a]])
        self.kb_ptr = ivec(kb_ptr)
        self.kb_joint = ivec([i for x in kb for i in x])
        # everything packed into one int64 and one float64 array: two kernel arguments instead
        # of thirteen (numba's dispatch costs a fraction of a µs per array argument)
        self.ints = ro(np.concatenate([[J, K, A, B, len(self.ch_joint), len(self.kb_joint)],
                                       self.parents, self.att_kp, self.att_joint, self.ch_ptr,
                                       self.ch_joint, self.ch_slot, self.kb_ptr, self.kb_joint]), np.int64)
        self.floats = ro(np.concatenate([self.rel.ravel(), self.drel.ravel(), self.att_w,
                                         self.att_off.ravel(), self.att_doff.ravel()]))

    def check_inputs(self, w_T_root, theta) -> tuple[np.ndarray, np.ndarray]:
        """Validated (T,4,4) root poses and (T, 3(J−1)) joint rotations (InputError otherwise).

        Fast path for C-contiguous float64 arrays of the right shapes (one compiled scan);
        anything else, or a failed scan, goes through the checks that name the bad input.
        """
        r, th = w_T_root, theta
        if (type(r) is np.ndarray and type(th) is np.ndarray and r.dtype == np.float64
                and th.dtype == np.float64 and r.ndim == 3 and r.shape[1:] == (4, 4)
                and th.shape == (r.shape[0], self.n_theta) and r.flags.c_contiguous
                and th.flags.c_contiguous and first_bad_input(r, th, ORTHO_TOL) == 0):
            return r, th
        roots = check_poses(w_T_root, "root pose w_T_root", (None,))
        thetas = check_array(theta, "joint rotations theta", (len(roots), self.n_theta))
        return roots, thetas

    def forward_kinematics(self, w_T_root, theta, jacobians: bool = False) -> Kinematics:
        """Posed keypoints, joints and rotations (and Jacobians); see the module docstring."""
        roots, thetas = self.check_inputs(w_T_root, theta)
        T, J, K, B = len(roots), self.n_joints, self.n_keypoints, self.n_betas
        points, joints, rotations = np.empty((T, K, 3)), np.empty((T, J, 3)), np.empty((T, J, 3, 3))
        if jacobians:
            d_root, d_theta, d_beta = np.empty((T, K, 3, 6)), np.empty((T, K, 3, self.n_theta)), np.empty((T, K, 3, B))
        else:
            d_root, d_theta, d_beta = (np.empty((0, 0, 3, 6)), np.empty((0, 0, 3, self.n_theta)),
                                       np.empty((0, 0, 3, B)))
        _fk_batch(roots, thetas, self.ints, self.floats, points, joints, rotations, d_root, d_theta,
                  d_beta, bool(jacobians))
        if not jacobians:
            return Kinematics(points, joints, rotations, names=self.names)
        return Kinematics(points, joints, rotations, d_root, d_theta, d_beta, self.names)


_CACHE: "weakref.WeakKeyDictionary[BodyModel, OrderedDict]" = weakref.WeakKeyDictionary()
_CACHE_SIZE = 16  # prepared (layout, β) per model kept


def prepare_body(model: BodyModel, layout: str = "joints", betas=None, cache: bool = True) -> BodyKernel:
    """The :class:`BodyKernel` of (model, layout, β), cached per model (LRU of 16 (layout, β)).

    ``betas=None`` means the mean shape (zeros). The cache assumes a model's tables do not change
    after construction; pass ``cache=False`` (or build a new model) if they do.
    """
    if betas is None:
        betas = np.zeros(getattr(model, "n_betas", 0))
    if not cache:
        return BodyKernel(model, layout, betas)
    b = model.check_betas(betas) if isinstance(model, BodyModel) else betas
    key = (layout, b.tobytes()) if isinstance(layout, str) else None
    try:
        per_model = _CACHE.get(model)
        if per_model is None:
            per_model = _CACHE[model] = OrderedDict()
    except TypeError:  # unhashable / not weak-referenceable model: no caching
        return BodyKernel(model, layout, betas)
    kern = per_model.get(key) if key is not None else None
    if kern is None:
        kern = BodyKernel(model, layout, b)
        per_model[key] = kern
        if len(per_model) > _CACHE_SIZE:
            per_model.popitem(last=False)
    else:
        per_model.move_to_end(key)
    return kern


def forward_kinematics(model: BodyModel, w_T_root, theta, betas, layout: str = "joints",
                       jacobians: bool = False) -> Kinematics:
    """Posed world keypoints of ``layout``, joints and joint rotations for T frames.

    w_T_root (T,4,4) (or gtsam Pose3s), theta (T,3(J−1)) rad, betas (B,). Returns
    :class:`Kinematics`; with ``jacobians=True`` also d_root (T,K,3,6), d_theta (T,K,3,3(J−1)),
    d_beta (T,K,3,B). Bad shapes, NaN/inf, non-rigid poses, wrong β length or an unknown
    layout raise :class:`InputError` naming the input.
    """
    return prepare_body(model, layout, betas).forward_kinematics(w_T_root, theta, jacobians)


def active_theta(model: BodyModel, layout: str) -> np.ndarray:
    """Indices of the θ entries that move some keypoint of ``layout`` on ``model``.

    The structural non-zeros of ∂points/∂θ at a random pose (an entry that moves a keypoint at
    one pose moves it at almost every pose). The others — e.g. wrist and hand rotations for a
    layout without hand keypoints — influence no measurement: an estimator can leave them out of
    its state, where priors alone would hold them at their mean.
    """
    kern = prepare_body(model, layout, np.zeros(model.n_betas))
    th = np.random.default_rng(0).normal(0.0, 0.3, (1, kern.n_theta))
    fk = kern.forward_kinematics(np.eye(4)[None], th, jacobians=True)
    return np.flatnonzero(np.abs(fk.d_theta[0]).max(axis=(0, 1)) > 1e-12)


__all__ = ["BodyKernel", "Kinematics", "active_theta", "fk_frame_kernel", "forward_kinematics", "prepare_body",
           "unpack_constants"]
