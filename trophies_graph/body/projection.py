"""Fused forward kinematics + projection of a body's keypoints into C cameras, with Jacobians.

Shapes: T frames, C cameras, K keypoints, B shape parameters, n_θ = 3(J−1) (69 for SMPL-24).
For keypoint p_k (world, see ``kinematics.py``) and camera i with pose ``w_T_c = (R_i, t_i)``::

    p_c = R_iᵀ (p_k − t_i),   uv = π_i(p_c)   (OpenCV distortion + pinhole, ``camera.py``)
    A   = ∂uv/∂p_c · R_iᵀ                     (2×3, ∂uv/∂p_k)
    ∂uv/∂ξ_root = A · ∂p_k/∂ξ_root,   ∂uv/∂θ = A · ∂p_k/∂θ,   ∂uv/∂β = A · ∂p_k/∂β
    ∂uv/∂ξ_cam  = ∂uv/∂p_c · [[p_c]×, −I]       (right perturbation w_T_c·Exp([ω, v]))

A keypoint with z ≤ ``camera.MIN_DEPTH`` in a camera is invalid there: ``valid`` is False and
its uv and Jacobian rows are 0 (never NaN), so a factor can turn it into a zero row.

Use :func:`project_body` for one-off calls; an optimiser prepares the body once
(:func:`trophies_graph.body.kinematics.prepare_body`) and the intrinsics once
(:func:`trophies_graph.camera.intrinsics_array`) and calls :func:`project_prepared`, optionally
reusing the output buffers through ``out=``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numba import njit, prange

from trophies_graph.body.kinematics import BodyKernel, fk_frame_kernel, prepare_body, unpack_constants
from trophies_graph.body.model import BodyModel
from trophies_graph.body.so3 import ORTHO_TOL, as_pose_array, check_poses, pose_code_kernel
from trophies_graph.camera import intrinsics_array, project_point_scalar
from trophies_graph.errors import InputError


@njit(cache=True, error_model="numpy")
def _project_frames(roots, thetas, ints, floats, intr, cams, uv, valid, points, d_root, d_theta,
                    d_beta, d_cam, jac, t0, t1):
    """Frames t0 ≤ t < t1 of the fused FK + projection (outputs preallocated, no checks)."""
    parents, rel, drel, att_kp, att_joint, att_w, att_off, att_doff, ch_ptr, ch_joint = unpack_constants(ints, floats)
    J = parents.shape[0]
    K = points.shape[1]
    B = drel.shape[2]
    C = intr.shape[0]
    NT = thetas.shape[1]
    moving = cams.shape[0] > 1
    Rw = np.empty((J, 3, 3))
    cw = np.empty((J, 3))
    M = np.empty((J, 3, 3))
    dcw = np.empty((J, 3, B))
    dR = np.empty((K, 3, 6))
    dT = np.empty((K, 3, NT))
    dB = np.empty((K, 3, B))
    for t in range(t0, t1):
        fk_frame_kernel(roots[t], thetas[t], parents, rel, drel, att_kp, att_joint, att_w, att_off,
                        att_doff, ch_ptr, ch_joint, Rw, cw, M, dcw, points[t], dR, dT, dB, jac)
        for c in range(C):
            tc = t if moving else 0
            fx, fy, cx, cy = intr[c, 0], intr[c, 1], intr[c, 2], intr[c, 3]
            k1, k2, p1, p2, k3 = intr[c, 4], intr[c, 5], intr[c, 6], intr[c, 7], intr[c, 8]
            r00, r01, r02 = cams[tc, c, 0, 0], cams[tc, c, 0, 1], cams[tc, c, 0, 2]
            r10, r11, r12 = cams[tc, c, 1, 0], cams[tc, c, 1, 1], cams[tc, c, 1, 2]
            r20, r21, r22 = cams[tc, c, 2, 0], cams[tc, c, 2, 1], cams[tc, c, 2, 2]
            tx, ty, tz = cams[tc, c, 0, 3], cams[tc, c, 1, 3], cams[tc, c, 2, 3]
            for k in range(K):
                dx = points[t, k, 0] - tx
                dy = points[t, k, 1] - ty
                dz = points[t, k, 2] - tz
                X = r00 * dx + r10 * dy + r20 * dz  # p_c = Rᵀ (p − t)
                Y = r01 * dx + r11 * dy + r21 * dz
                Z = r02 * dx + r12 * dy + r22 * dz
                u, v, ok, j00, j01, j02, j10, j11, j12 = project_point_scalar(
                    fx, fy, cx, cy, k1, k2, p1, p2, k3, X, Y, Z)
                uv[t, c, k, 0] = u
                uv[t, c, k, 1] = v
                valid[t, c, k] = ok
                if not jac:
                    continue
                # (invalid points have J = 0, so every row below is 0 for them)
                for i in range(2):
                    if i == 0:
                        j0, j1, j2 = j00, j01, j02
                    else:
                        j0, j1, j2 = j10, j11, j12
                    # camera: ∂uv/∂p_c · [[p_c]×, −I]
                    d_cam[t, c, k, i, 0] = j1 * Z - j2 * Y
                    d_cam[t, c, k, i, 1] = j2 * X - j0 * Z
                    d_cam[t, c, k, i, 2] = j0 * Y - j1 * X
                    d_cam[t, c, k, i, 3] = -j0
                    d_cam[t, c, k, i, 4] = -j1
                    d_cam[t, c, k, i, 5] = -j2
                    # body: row i of A = ∂uv/∂p_c · Rᵀ times the dense ∂p_k/∂(ξ_root, θ, β)
                    a0 = j0 * r00 + j1 * r01 + j2 * r02
                    a1 = j0 * r10 + j1 * r11 + j2 * r12
                    a2 = j0 * r20 + j1 * r21 + j2 * r22
                    for n in range(6):
                        d_root[t, c, k, i, n] = a0 * dR[k, 0, n] + a1 * dR[k, 1, n] + a2 * dR[k, 2, n]
                    for n in range(NT):
                        d_theta[t, c, k, i, n] = a0 * dT[k, 0, n] + a1 * dT[k, 1, n] + a2 * dT[k, 2, n]
                    for n in range(B):
                        d_beta[t, c, k, i, n] = a0 * dB[k, 0, n] + a1 * dB[k, 1, n] + a2 * dB[k, 2, n]


@njit(cache=True, parallel=True)
def _project_frames_parallel(roots, thetas, ints, floats, intr, cams, uv, valid, points, d_root,
                             d_theta, d_beta, d_cam, jac, n_chunks):
    """:func:`_project_frames` over all frames, split into ``n_chunks`` contiguous chunks run in
    parallel (each chunk has its own scratch; chunks write disjoint output frames)."""
    T = roots.shape[0]
    for c in prange(n_chunks):
        _project_frames(roots, thetas, ints, floats, intr, cams, uv, valid, points, d_root, d_theta,
                        d_beta, d_cam, jac, (c * T) // n_chunks, ((c + 1) * T) // n_chunks)


@njit(cache=True)
def _first_bad_camera(cams, intr, tol):
    """0 if every camera pose is rigid and finite and every intrinsics row finite with fx, fy > 0."""
    for t in range(cams.shape[0]):
        for c in range(cams.shape[1]):
            if pose_code_kernel(cams[t, c], tol):
                return 1
    for c in range(intr.shape[0]):
        for n in range(9):
            if not math.isfinite(intr[c, n]):
                return 2
        if not (intr[c, 0] > 0.0 and intr[c, 1] > 0.0):
            return 2
    return 0


@dataclass
class BodyProjection:
    """Keypoints of one body projected into C cameras over T frames (pixels).

    uv (T,C,K,2); valid (T,C,K) bool (in front of the camera; uv and Jacobians 0 elsewhere);
    points (T,K,3) world keypoints (m); with Jacobians: d_root (T,C,K,2,6) w.r.t. the right
    perturbation [ω, v] of w_T_root, d_theta (T,C,K,2,n_θ), d_beta (T,C,K,2,B), d_cam
    (T,C,K,2,6) w.r.t. the right perturbation of w_T_c (of frame t for moving cameras);
    otherwise those are None. ``names`` (K,) keypoint names.
    """

    uv: np.ndarray
    valid: np.ndarray
    points: np.ndarray
    d_root: np.ndarray | None = None
    d_theta: np.ndarray | None = None
    d_beta: np.ndarray | None = None
    d_cam: np.ndarray | None = None
    names: tuple[str, ...] = ()


def _check_cameras(w_T_c, T: int, C: int) -> np.ndarray:
    a = as_pose_array(w_T_c)
    ndim = np.ndim(a)
    if ndim == 3:
        return check_poses(a, "camera poses w_T_c (static, C×4×4)", (C,))[None]
    if ndim == 4:
        return check_poses(a, "camera poses w_T_c (moving, T×C×4×4)", (T, C))
    shape = "×".join(map(str, np.shape(a))) or "scalar"
    raise InputError(f"camera poses w_T_c: expected {C}×4×4 (static) or {T}×{C}×4×4 (moving), got {shape}")


def _buffer(out, name, shape, dtype):
    a = getattr(out, name, None)
    if (not isinstance(a, np.ndarray) or a.shape != shape or a.dtype != dtype
            or not a.flags.c_contiguous or not a.flags.writeable):
        raise InputError(f"out.{name}: expected a writeable C-contiguous {np.dtype(dtype).name} array "
                         f"of shape {'×'.join(map(str, shape))}")
    return a


#: Below this many frames the kernel runs on one thread.
PARALLEL_MIN_FRAMES = 16


def project_prepared(body: BodyKernel, w_T_root, theta, intrinsics, w_T_c, jacobians: bool = True,
                     out: BodyProjection | None = None, threads: int | None = None) -> BodyProjection:
    """Project ``body``'s keypoints into C cameras for T frames (one numba kernel call).

    w_T_root (T,4,4), theta (T,n_θ), intrinsics a list of C :class:`Intrinsics` or the (C,9)
    array of :func:`intrinsics_array`, w_T_c (C,4,4) static or (T,C,4,4) moving. ``out``: a
    previous :class:`BodyProjection` of the same shapes whose arrays are overwritten (saves the
    allocation in repeated calls; the returned object is ``out``). ``threads``: frames are split
    over this many threads (default: numba's thread count when T ≥ PARALLEL_MIN_FRAMES, else 1).
    """
    if not isinstance(body, BodyKernel):
        raise InputError(f"body: expected a BodyKernel (see prepare_body), got {type(body).__name__}")
    roots, thetas = body.check_inputs(w_T_root, theta)
    T = len(roots)
    if (type(intrinsics) is np.ndarray and type(w_T_c) is np.ndarray and intrinsics.dtype == np.float64
            and w_T_c.dtype == np.float64 and intrinsics.ndim == 2 and intrinsics.shape[1] == 9
            and intrinsics.flags.c_contiguous and w_T_c.flags.c_contiguous
            and w_T_c.shape[-3:] == (intrinsics.shape[0], 4, 4)
            and (w_T_c.ndim == 3 or (w_T_c.ndim == 4 and w_T_c.shape[0] == T))):
        intr = intrinsics
        cams = w_T_c if w_T_c.ndim == 4 else w_T_c.reshape((1,) + w_T_c.shape)
        if _first_bad_camera(cams, intr, ORTHO_TOL):  # let the slow checks name the input
            intr = intrinsics_array(intrinsics)
            cams = _check_cameras(w_T_c, T, len(intr))
    else:
        intr = intrinsics_array(intrinsics)
        cams = _check_cameras(w_T_c, T, len(intr))
    C, K, B, NT = len(intr), body.n_keypoints, body.n_betas, body.n_theta
    jac = bool(jacobians)
    if out is None:
        uv, valid, points = np.empty((T, C, K, 2)), np.empty((T, C, K), dtype=np.bool_), np.empty((T, K, 3))
        if jac:
            jr, jt, jb, jc = (np.empty((T, C, K, 2, 6)), np.empty((T, C, K, 2, NT)),
                              np.empty((T, C, K, 2, B)), np.empty((T, C, K, 2, 6)))
    else:
        if not isinstance(out, BodyProjection):
            raise InputError(f"out: expected a BodyProjection, got {type(out).__name__}")
        uv = _buffer(out, "uv", (T, C, K, 2), np.float64)
        valid = _buffer(out, "valid", (T, C, K), np.bool_)
        points = _buffer(out, "points", (T, K, 3), np.float64)
        if jac:
            jr = _buffer(out, "d_root", (T, C, K, 2, 6), np.float64)
            jt = _buffer(out, "d_theta", (T, C, K, 2, NT), np.float64)
            jb = _buffer(out, "d_beta", (T, C, K, 2, B), np.float64)
            jc = _buffer(out, "d_cam", (T, C, K, 2, 6), np.float64)
    if not jac:
        jr = jc = np.empty((0, 0, 0, 2, 6))
        jt, jb = np.empty((0, 0, 0, 2, NT)), np.empty((0, 0, 0, 2, B))
    n = (numba.get_num_threads() if T >= PARALLEL_MIN_FRAMES else 1) if threads is None else int(threads)
    n = max(1, min(n, T, numba.config.NUMBA_NUM_THREADS))
    if n == 1:
        _project_frames(roots, thetas, body.ints, body.floats, intr, cams, uv, valid, points,
                        jr, jt, jb, jc, jac, 0, T)
    else:
        _project_frames_parallel(roots, thetas, body.ints, body.floats, intr, cams, uv, valid, points,
                                 jr, jt, jb, jc, jac, n)
    if out is None:
        if jac:
            return BodyProjection(uv, valid, points, jr, jt, jb, jc, body.names)
        return BodyProjection(uv, valid, points, names=body.names)
    if not jac:
        out.d_root = out.d_theta = out.d_beta = out.d_cam = None
    out.names = body.names
    return out


def project_body(model: BodyModel, w_T_root, theta, betas, layout: str, intrinsics, w_T_c,
                 jacobians: bool = True) -> BodyProjection:
    """Keypoints of ``layout`` on ``model`` posed by (w_T_root, θ, β), projected into C cameras.

    w_T_root (T,4,4), theta (T,n_θ) rad, betas (B,), intrinsics a list of C Intrinsics, w_T_c
    (C,4,4) static or (T,C,4,4) moving (camera → world). Returns :class:`BodyProjection`. The
    model constants are prepared once per (model, layout, β) and cached.
    """
    return project_prepared(prepare_body(model, layout, betas), w_T_root, theta, intrinsics, w_T_c,
                            jacobians)


__all__ = ["BodyProjection", "project_body", "project_prepared"]
