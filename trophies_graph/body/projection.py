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

Performance (``trophies-graph bench fk``; builtin body, coco23, 4 cameras, all Jacobians, one
thread, 2-core shared VM): one frame ≈ 20 µs through the prepared path (≈ 12 µs of it the
kernel), 300 frames ≈ 19 µs per frame. ∂uv/∂θ is computed from the non-zero 3×3 blocks only
(a keypoint depends on the ≈ 4 joints above it); large batches write their Jacobians with
non-temporal stores and recycle their output block (see ``_jacobian_arrays``).

Numba caches each kernel on disk next to its source file and does not notice edits to kernels
it calls from other files (``geometry.py``, ``camera.py``, ``kinematics.py``): after editing those,
delete the ``*.nbi`` / ``*.nbc`` files in ``__pycache__`` (or ``$NUMBA_CACHE_DIR``).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

import numba
import numpy as np
from llvmlite import ir
from numba import njit, prange, types
from numba.extending import intrinsic

from trophies_graph.body.kinematics import BodyKernel, fk_frame_kernel, prepare_body, unpack_constants
from trophies_graph.body.model import BodyModel
from trophies_graph.camera import intrinsics_array, project_point_scalar
from trophies_graph.errors import InputError
from trophies_graph.geometry import ORTHO_TOL, as_pose_array, check_poses, pose_code_kernel

# ---------------------------------------------------------------------- streaming stores
# The batched outputs (≈135 kB per frame for 4 cameras × 23 keypoints) do not fit in cache.
# Ordinary stores first read every cache line they write (write-allocate), which halves the
# bandwidth; non-temporal stores skip that read. The batched path therefore computes one frame
# into cache-resident scratch and streams it out; small calls keep ordinary stores (their
# caller reads the result right away).


@intrinsic
def _nt_store4(typingctx, arr, idx, a, b, c, d):
    """Non-temporal store of the 4 doubles (a, b, c, d) at arr[idx:idx+4] (32-byte aligned)."""
    sig = types.void(arr, idx, a, b, c, d)

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        ptr = builder.gep(ary.data, [args[1]])
        vty = ir.VectorType(ir.DoubleType(), 4)
        vec = ir.Constant(vty, ir.Undefined)
        for i in range(4):
            vec = builder.insert_element(vec, args[2 + i], ir.Constant(ir.IntType(32), i))
        store = builder.store(vec, builder.bitcast(ptr, vty.as_pointer()), align=32)
        store.set_metadata("nontemporal", builder.module.add_metadata([ir.Constant(ir.IntType(32), 1)]))
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _store_fence(typingctx):
    """Order the preceding non-temporal stores before any later store (x86 sfence/mfence)."""
    sig = types.void()

    def codegen(context, builder, signature, args):
        builder.fence("seq_cst")
        return context.get_dummy_value()

    return sig, codegen


@njit(cache=True)
def _stream_copy(dst, offset, src):
    """dst[offset:offset+len(src)] = src (1-D float64), non-temporal for the aligned body."""
    n = src.shape[0]
    i = 0
    head = ((32 - (dst.ctypes.data + 8 * offset) % 32) % 32) // 8
    while i < n and i < head:
        dst[offset + i] = src[i]
        i += 1
    while i + 4 <= n:
        _nt_store4(dst, offset + i, src[i], src[i + 1], src[i + 2], src[i + 3])
        i += 4
    while i < n:
        dst[offset + i] = src[i]
        i += 1


#: Outputs larger than this (bytes) are written with streaming stores.
STREAM_MIN_BYTES = 4 << 20

# ---------------------------------------------------------------------- kernels


@njit(cache=True, error_model="numpy")
def _project_one(root, theta, parents, rel, drel, att_kp, att_joint, att_w, att_off, att_doff,
                 ch_ptr, ch_joint, ch_slot, kb_ptr, kb_joint, intr, cams, Rw, cw, M, dcw, dR,
                 blocks, dB, uv, valid, points, d_root, d_theta, d_beta, d_cam, jac, zero_theta):
    """One frame: FK then projection into C cameras (cams (C,4,4)); outputs (C,K,…) of frame t.

    Only the non-zero blocks of d_theta are written; the rest is zeroed if ``zero_theta``
    (otherwise the caller guarantees it is already zero).
    """
    K = points.shape[0]
    B = drel.shape[2]
    C = intr.shape[0]
    fk_frame_kernel(root, theta, parents, rel, drel, att_kp, att_joint, att_w, att_off,
                    att_doff, ch_ptr, ch_joint, ch_slot, Rw, cw, M, dcw, points, dR, blocks, dB, jac)
    if jac and zero_theta:
        d_theta.reshape(d_theta.size)[:] = 0.0  # one memset; the non-zero blocks are written below
    for c in range(C):
        fx, fy, cx, cy = intr[c, 0], intr[c, 1], intr[c, 2], intr[c, 3]
        k1, k2, p1, p2, k3 = intr[c, 4], intr[c, 5], intr[c, 6], intr[c, 7], intr[c, 8]
        r00, r01, r02 = cams[c, 0, 0], cams[c, 0, 1], cams[c, 0, 2]
        r10, r11, r12 = cams[c, 1, 0], cams[c, 1, 1], cams[c, 1, 2]
        r20, r21, r22 = cams[c, 2, 0], cams[c, 2, 1], cams[c, 2, 2]
        tx, ty, tz = cams[c, 0, 3], cams[c, 1, 3], cams[c, 2, 3]
        for k in range(K):
            dx = points[k, 0] - tx
            dy = points[k, 1] - ty
            dz = points[k, 2] - tz
            X = r00 * dx + r10 * dy + r20 * dz  # p_c = Rᵀ (p − t)
            Y = r01 * dx + r11 * dy + r21 * dz
            Z = r02 * dx + r12 * dy + r22 * dz
            u, v, ok, j00, j01, j02, j10, j11, j12 = project_point_scalar(
                fx, fy, cx, cy, k1, k2, p1, p2, k3, X, Y, Z)
            uv[c, k, 0] = u
            uv[c, k, 1] = v
            valid[c, k] = ok
            if not jac:
                continue
            # (invalid points have J = 0, so every row below is 0 for them)
            # camera: ∂uv/∂p_c · [[p_c]×, −I]
            d_cam[c, k, 0, 0] = j01 * Z - j02 * Y
            d_cam[c, k, 0, 1] = j02 * X - j00 * Z
            d_cam[c, k, 0, 2] = j00 * Y - j01 * X
            d_cam[c, k, 0, 3] = -j00
            d_cam[c, k, 0, 4] = -j01
            d_cam[c, k, 0, 5] = -j02
            d_cam[c, k, 1, 0] = j11 * Z - j12 * Y
            d_cam[c, k, 1, 1] = j12 * X - j10 * Z
            d_cam[c, k, 1, 2] = j10 * Y - j11 * X
            d_cam[c, k, 1, 3] = -j10
            d_cam[c, k, 1, 4] = -j11
            d_cam[c, k, 1, 5] = -j12
            # body: A = ∂uv/∂p_c · Rᵀ (rows a, b) times ∂p_k/∂(ξ_root, θ, β); both rows per pass
            a0 = j00 * r00 + j01 * r01 + j02 * r02
            a1 = j00 * r10 + j01 * r11 + j02 * r12
            a2 = j00 * r20 + j01 * r21 + j02 * r22
            b0 = j10 * r00 + j11 * r01 + j12 * r02
            b1 = j10 * r10 + j11 * r11 + j12 * r12
            b2 = j10 * r20 + j11 * r21 + j12 * r22
            for n in range(6):
                e0, e1, e2 = dR[k, 0, n], dR[k, 1, n], dR[k, 2, n]
                d_root[c, k, 0, n] = a0 * e0 + a1 * e1 + a2 * e2
                d_root[c, k, 1, n] = b0 * e0 + b1 * e1 + b2 * e2
            for s in range(kb_ptr[k], kb_ptr[k + 1]):
                o = 3 * (kb_joint[s] - 1)
                for m in range(3):
                    e0, e1, e2 = blocks[s, 0, m], blocks[s, 1, m], blocks[s, 2, m]
                    d_theta[c, k, 0, o + m] = a0 * e0 + a1 * e1 + a2 * e2
                    d_theta[c, k, 1, o + m] = b0 * e0 + b1 * e1 + b2 * e2
            for n in range(B):
                e0, e1, e2 = dB[k, 0, n], dB[k, 1, n], dB[k, 2, n]
                d_beta[c, k, 0, n] = a0 * e0 + a1 * e1 + a2 * e2
                d_beta[c, k, 1, n] = b0 * e0 + b1 * e1 + b2 * e2


@njit(cache=True, error_model="numpy")
def _project_frames(roots, thetas, ints, floats, intr, cams, uv, valid, points, d_root, d_theta,
                    d_beta, d_cam, jac, stream, t0, t1):
    """Frames t0 ≤ t < t1 of the fused FK + projection (outputs preallocated, no checks).

    ``stream``: compute each frame into scratch and write its Jacobians out with non-temporal
    stores (for outputs much larger than the cache).
    """
    (parents, rel, drel, att_kp, att_joint, att_w, att_off, att_doff, ch_ptr, ch_joint, ch_slot,
     kb_ptr, kb_joint) = unpack_constants(ints, floats)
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
    blocks = np.empty((kb_joint.shape[0], 3, 3))
    dB = np.empty((K, 3, B))
    direct = jac and not stream
    # frame scratch for the Jacobians of one frame when they are streamed (empty otherwise: with
    # jac False nothing is written to it)
    n = C if stream else 0
    sr = np.empty((n, K, 2, 6))
    st = np.zeros((n, K, 2, NT))  # stays zero outside the fixed non-zero blocks
    sb = np.empty((n, K, 2, B))
    sc = np.empty((n, K, 2, 6))
    if stream:
        fr, ft, fb, fc = (d_root.reshape(d_root.size), d_theta.reshape(d_theta.size),
                          d_beta.reshape(d_beta.size), d_cam.reshape(d_cam.size))
        fsr, fst, fsb, fsc = sr.reshape(sr.size), st.reshape(st.size), sb.reshape(sb.size), sc.reshape(sc.size)
    for t in range(t0, t1):
        cam = cams[t if moving else 0]
        if direct:
            _project_one(roots[t], thetas[t], parents, rel, drel, att_kp, att_joint, att_w, att_off,
                         att_doff, ch_ptr, ch_joint, ch_slot, kb_ptr, kb_joint, intr, cam, Rw, cw, M,
                         dcw, dR, blocks, dB, uv[t], valid[t], points[t], d_root[t], d_theta[t],
                         d_beta[t], d_cam[t], jac, True)
            continue
        _project_one(roots[t], thetas[t], parents, rel, drel, att_kp, att_joint, att_w, att_off,
                     att_doff, ch_ptr, ch_joint, ch_slot, kb_ptr, kb_joint, intr, cam, Rw, cw, M,
                     dcw, dR, blocks, dB, uv[t], valid[t], points[t], sr, st, sb, sc, jac, False)
        if stream and jac:
            _stream_copy(fr, t * sr.size, fsr)
            _stream_copy(ft, t * st.size, fst)
            _stream_copy(fb, t * sb.size, fsb)
            _stream_copy(fc, t * sc.size, fsc)
    if stream:
        _store_fence()


@njit(cache=True, parallel=True)
def _project_frames_parallel(roots, thetas, ints, floats, intr, cams, uv, valid, points, d_root,
                             d_theta, d_beta, d_cam, jac, stream, n_chunks):
    """:func:`_project_frames` over all frames, split into ``n_chunks`` contiguous chunks run in
    parallel (each chunk has its own scratch; chunks write disjoint output frames)."""
    T = roots.shape[0]
    for c in prange(n_chunks):
        _project_frames(roots, thetas, ints, floats, intr, cams, uv, valid, points, d_root, d_theta,
                        d_beta, d_cam, jac, stream, (c * T) // n_chunks, ((c + 1) * T) // n_chunks)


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
            or not a.flags.c_contiguous or not a.flags.writeable or not a.flags.aligned):
        raise InputError(f"out.{name}: expected a writeable, aligned, C-contiguous {np.dtype(dtype).name} "
                         f"array of shape {'×'.join(map(str, shape))}")
    return a


#: Jacobian blocks at least this large (bytes) are recycled between calls (see _jacobian_arrays).
RECYCLE_MIN_BYTES = 1 << 20
_RECYCLE: dict[int, np.ndarray] = {}  # block size → block, at most _RECYCLE_SLOTS entries
_RECYCLE_SLOTS = 2
_REFCOUNT_OK = getattr(sys, "_is_gil_enabled", lambda: True)()  # refcounts are exact with the GIL


def _jacobian_arrays(T, C, K, NT, B):
    """d_root, d_theta, d_beta, d_cam as C-contiguous views of one float64 block.

    Large blocks (≥ RECYCLE_MIN_BYTES) are kept after use and handed out again once no array of
    an earlier result refers to them (its reference count shows only this cache): a fresh block
    of tens of MB is page-faulted in by the OS on every call, which costs more than the kernel
    (docs/DECISIONS.md). Results still alive are never
    overwritten. :func:`release_buffers` drops the kept blocks.
    """
    n = T * C * K * 2
    sizes = (6, NT, B, 6)
    total = n * sum(sizes)
    buf = None
    if _REFCOUNT_OK and 8 * total >= RECYCLE_MIN_BYTES:
        buf = _RECYCLE.get(total)
        # references: the dict, `buf`, getrefcount's argument; any live view adds one
        if buf is not None and sys.getrefcount(buf) != 3:
            buf = None
        if buf is None:
            buf = np.empty(total)
            _RECYCLE.pop(total, None)
            while len(_RECYCLE) >= _RECYCLE_SLOTS:
                _RECYCLE.pop(next(iter(_RECYCLE)))
            _RECYCLE[total] = buf
    else:
        buf = np.empty(total)
    out, o = [], 0
    for w in sizes:
        out.append(buf[o:o + n * w].reshape(T, C, K, 2, w))
        o += n * w
    return out


def release_buffers() -> None:
    """Free the Jacobian blocks kept for reuse by large batched calls."""
    _RECYCLE.clear()


def project_prepared(body: BodyKernel, w_T_root, theta, intrinsics, w_T_c, jacobians: bool = True,
                     out: BodyProjection | None = None, threads: int | None = None) -> BodyProjection:
    """Project ``body``'s keypoints into C cameras for T frames (one numba kernel call).

    w_T_root (T,4,4), theta (T,n_θ), intrinsics a list of C :class:`Intrinsics` or the (C,9)
    array of :func:`intrinsics_array`, w_T_c (C,4,4) static or (T,C,4,4) moving. ``out``: a
    previous :class:`BodyProjection` of the same shapes whose arrays are overwritten (saves the
    allocation in repeated calls; the returned object is ``out``). ``threads``: split the frames
    over this many numba threads (default 1: a library call should not grab every core of a
    shared machine; 2 threads roughly halve the time of a large batch on an idle machine).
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
            jr, jt, jb, jc = _jacobian_arrays(T, C, K, NT, B)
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
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, (int, np.integer))
                                or threads < 1):
        raise InputError(f"threads: expected a positive integer or None, got {threads!r}")
    n = 1 if threads is None else max(1, min(int(threads), T, numba.config.NUMBA_NUM_THREADS))
    stream = jac and 8 * T * C * K * 2 * (NT + B + 12) >= STREAM_MIN_BYTES
    if n == 1:
        _project_frames(roots, thetas, body.ints, body.floats, intr, cams, uv, valid, points,
                        jr, jt, jb, jc, jac, stream, 0, T)
    else:
        _project_frames_parallel(roots, thetas, body.ints, body.floats, intr, cams, uv, valid, points,
                                 jr, jt, jb, jc, jac, stream, n)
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


__all__ = ["BodyProjection", "project_body", "project_prepared", "release_buffers"]
