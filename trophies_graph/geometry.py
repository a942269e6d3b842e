"""Geometry in one place: SO(3) exp/log and Jacobians, rigid-pose checks, similarities.

Everything that rotates, moves or scales points comes from here (as keys come from
``keys``): ``hat``, ``exp_so3`` / ``log_so3`` and their Jacobians (numba kernels for reuse
inside other kernels), ``check_poses``, ``rotation_between``, ``rotation_angle_deg``,
``look_at``, and :class:`Similarity` (p ↦ s·R·p + t) with ``umeyama``.

SO(3) conventions

Conventions (gtsam's): a rotation vector ω (rad, axis·angle) maps to ``R = Exp(ω)``;
``Exp(ω + δ) ≈ Exp(J_l(ω)·δ)·Exp(ω) = Exp(ω)·Exp(J_r(ω)·δ)``, with ``J_r(ω) = J_l(−ω) = J_l(ω)ᵀ``.
With θ = |ω| and W = [ω]× (the hat / cross-product matrix):

- ``Exp(ω)    = I + (sin θ/θ) W + ((1−cos θ)/θ²) W²``
- ``J_l(ω)    = I + ((1−cos θ)/θ²) W + ((θ−sin θ)/θ³) W²``
- ``J_l(ω)⁻¹  = I − ½ W + (1/θ² − cot(θ/2)/(2θ)) W²``

Every coefficient is evaluated without cancellation — half-angle forms such as
``(1−cos θ)/θ² = ½ (sin(θ/2)/(θ/2))²``, and series for (θ−sin θ)/θ³ and the inverse-Jacobian
coefficient below θ = 0.2 — so the results are exact to rounding (no NaN) at θ = 0 and accurate
up to π. ``log`` recovers the axis from the symmetric part of R near π (cos θ < −0.9).

The ``*_kernel`` functions are numba ``@njit`` scalar kernels (no allocation, no checks) for
reuse inside other kernels; the numpy wrappers take (..., 3) / (..., 3, 3) float64 arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from trophies_graph.errors import InputError, check_array

_TAYLOR = 0.2  # below this angle, series for the cancelling coefficients (error < 1e-19)
_TINY = 1e-4  # below this angle, two-term series for sin θ/θ and (1−cos θ)/θ² (error < 1e-18)


@njit(cache=True, error_model="numpy")
def coefficients_kernel(theta):
    """(sin θ/θ, (1−cos θ)/θ², (θ−sin θ)/θ³) for θ ≥ 0, exact to rounding, finite at 0."""
    t2 = theta * theta
    if theta < _TINY:
        a = 1.0 - t2 / 6.0
        b = 0.5 - t2 / 24.0
        c = (1.0 / 6.0) - t2 / 120.0 * (1.0 - t2 / 42.0 * (1.0 - t2 / 72.0 * (1.0 - t2 / 110.0 * (1.0 - t2 / 156.0))))
        return a, b, c
    # half-angle forms: sin θ = 2 sin(θ/2) cos(θ/2), 1 − cos θ = 2 sin²(θ/2) (one sincos)
    h = 0.5 * theta
    sh = math.sin(h)
    ch = math.cos(h)
    q = sh / h
    a = q * ch
    b = 0.5 * q * q
    if theta < _TAYLOR:
        c = (1.0 / 6.0) - t2 / 120.0 * (1.0 - t2 / 42.0 * (1.0 - t2 / 72.0 * (1.0 - t2 / 110.0 * (1.0 - t2 / 156.0))))
    else:
        c = (theta - 2.0 * sh * ch) / (t2 * theta)
    return a, b, c


@njit(cache=True, error_model="numpy")
def exp_kernel(wx, wy, wz, R):
    """R (3×3, written) = Exp([wx, wy, wz])."""
    theta = math.sqrt(wx * wx + wy * wy + wz * wz)
    a, b, _ = coefficients_kernel(theta)
    xx, yy, zz = wx * wx, wy * wy, wz * wz
    xy, xz, yz = wx * wy, wx * wz, wy * wz
    R[0, 0] = 1.0 - b * (yy + zz)
    R[1, 1] = 1.0 - b * (xx + zz)
    R[2, 2] = 1.0 - b * (xx + yy)
    R[0, 1] = b * xy - a * wz
    R[1, 0] = b * xy + a * wz
    R[0, 2] = b * xz + a * wy
    R[2, 0] = b * xz - a * wy
    R[1, 2] = b * yz - a * wx
    R[2, 1] = b * yz + a * wx


@njit(cache=True, error_model="numpy")
def exp_jl_kernel(wx, wy, wz, R, Jl):
    """R = Exp(ω) and Jl = J_l(ω) (both 3×3, written), sharing the trigonometry."""
    theta = math.sqrt(wx * wx + wy * wy + wz * wz)
    a, b, c = coefficients_kernel(theta)
    xx, yy, zz = wx * wx, wy * wy, wz * wz
    xy, xz, yz = wx * wy, wx * wz, wy * wz
    # W² = ωωᵀ − θ² I
    R[0, 0] = 1.0 - b * (yy + zz)
    R[1, 1] = 1.0 - b * (xx + zz)
    R[2, 2] = 1.0 - b * (xx + yy)
    R[0, 1] = b * xy - a * wz
    R[1, 0] = b * xy + a * wz
    R[0, 2] = b * xz + a * wy
    R[2, 0] = b * xz - a * wy
    R[1, 2] = b * yz - a * wx
    R[2, 1] = b * yz + a * wx
    Jl[0, 0] = 1.0 - c * (yy + zz)
    Jl[1, 1] = 1.0 - c * (xx + zz)
    Jl[2, 2] = 1.0 - c * (xx + yy)
    Jl[0, 1] = c * xy - b * wz
    Jl[1, 0] = c * xy + b * wz
    Jl[0, 2] = c * xz + b * wy
    Jl[2, 0] = c * xz - b * wy
    Jl[1, 2] = c * yz - b * wx
    Jl[2, 1] = c * yz + b * wx


@njit(cache=True, error_model="numpy")
def jl_inv_kernel(wx, wy, wz, Ji):
    """Ji (3×3, written) = J_l(ω)⁻¹ = I − ½W + (1/θ² − cot(θ/2)/(2θ)) W²; singular only at θ = 2π."""
    theta = math.sqrt(wx * wx + wy * wy + wz * wz)
    t2 = theta * theta
    if theta < _TAYLOR:
        d = 1.0 / 12.0 + t2 * (1.0 / 720.0 + t2 * (1.0 / 30240.0 + t2 * (1.0 / 1209600.0 + t2 * (
            1.0 / 47900160.0 + t2 * (691.0 / 1307674368000.0)))))
    else:
        d = 1.0 / t2 - math.cos(0.5 * theta) / (2.0 * theta * math.sin(0.5 * theta))
    xx, yy, zz = wx * wx, wy * wy, wz * wz
    Ji[0, 0] = 1.0 - d * (yy + zz)
    Ji[1, 1] = 1.0 - d * (xx + zz)
    Ji[2, 2] = 1.0 - d * (xx + yy)
    Ji[0, 1] = d * wx * wy + 0.5 * wz
    Ji[1, 0] = d * wx * wy - 0.5 * wz
    Ji[0, 2] = d * wx * wz - 0.5 * wy
    Ji[2, 0] = d * wx * wz + 0.5 * wy
    Ji[1, 2] = d * wy * wz + 0.5 * wx
    Ji[2, 1] = d * wy * wz - 0.5 * wx


@njit(cache=True, error_model="numpy")
def log_kernel(R, w):
    """w (3,, written) = Log(R), |w| ≤ π. Near π the axis comes from the symmetric part of R."""
    sx = 0.5 * (R[2, 1] - R[1, 2])
    sy = 0.5 * (R[0, 2] - R[2, 0])
    sz = 0.5 * (R[1, 0] - R[0, 1])  # s = sin θ · axis
    cos_t = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    sin_t = math.sqrt(sx * sx + sy * sy + sz * sz)
    theta = math.atan2(sin_t, cos_t)
    if cos_t > -0.9:
        if theta < _TINY:
            f = 1.0 + theta * theta / 6.0
        else:
            f = theta / sin_t
        w[0] = f * sx
        w[1] = f * sy
        w[2] = f * sz
        return
    # (R + Rᵀ)/2 − cos θ I = (1 − cos θ) a aᵀ: take the column with the largest diagonal
    one_m = 1.0 - cos_t
    d0 = R[0, 0] - cos_t
    d1 = R[1, 1] - cos_t
    d2 = R[2, 2] - cos_t
    if d0 >= d1 and d0 >= d2:
        ax = d0
        ay = 0.5 * (R[0, 1] + R[1, 0])
        az = 0.5 * (R[0, 2] + R[2, 0])
        n = math.sqrt(d0 * one_m)
    elif d1 >= d2:
        ax = 0.5 * (R[0, 1] + R[1, 0])
        ay = d1
        az = 0.5 * (R[1, 2] + R[2, 1])
        n = math.sqrt(d1 * one_m)
    else:
        ax = 0.5 * (R[0, 2] + R[2, 0])
        ay = 0.5 * (R[1, 2] + R[2, 1])
        az = d2
        n = math.sqrt(d2 * one_m)
    ax /= n
    ay /= n
    az /= n
    if ax * sx + ay * sy + az * sz < 0.0:
        ax, ay, az = -ax, -ay, -az
    # renormalise the axis, then scale by θ
    n = math.sqrt(ax * ax + ay * ay + az * az)
    w[0] = theta * ax / n
    w[1] = theta * ay / n
    w[2] = theta * az / n


@njit(cache=True)
def _map_vec_to_mat(w, out, which):
    for i in range(w.shape[0]):
        if which == 0:
            exp_kernel(w[i, 0], w[i, 1], w[i, 2], out[i])
        elif which == 1:
            exp_jl_kernel(w[i, 0], w[i, 1], w[i, 2], np.empty((3, 3)), out[i])
        else:
            jl_inv_kernel(w[i, 0], w[i, 1], w[i, 2], out[i])


@njit(cache=True)
def _map_log(R, out):
    for i in range(R.shape[0]):
        log_kernel(R[i], out[i])


def _vec_input(w, name):
    w = np.asarray(w, dtype=np.float64)
    a = check_array(w.reshape(-1, 3) if w.ndim and w.shape[-1] == 3 else w, name, (None, 3))
    return a, w.shape[:-1]


def hat(w) -> np.ndarray:
    """[w]× (..., 3, 3), the cross-product matrix: hat(a) @ b = a × b."""
    w = np.asarray(w, dtype=np.float64)
    H = np.zeros(w.shape + (3,))
    H[..., 0, 1], H[..., 0, 2], H[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    H[..., 1, 0], H[..., 2, 0], H[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    return H


def exp_so3(w) -> np.ndarray:
    """Exp of axis-angle vectors (..., 3) rad → rotation matrices (..., 3, 3)."""
    a, lead = _vec_input(w, "axis-angle w")
    out = np.empty((len(a), 3, 3))
    _map_vec_to_mat(a, out, 0)
    return out.reshape(lead + (3, 3))


def log_so3(R) -> np.ndarray:
    """Log of rotation matrices (..., 3, 3) → axis-angle (..., 3), angle in [0, π]."""
    R = np.asarray(R, dtype=np.float64)
    if R.ndim < 2 or R.shape[-2:] != (3, 3):
        check_array(R, "rotation matrix R", (None, 3, 3))
    a = check_array(R.reshape(-1, 3, 3), "rotation matrix R", (None, 3, 3))
    out = np.empty((len(a), 3))
    _map_log(a, out)
    return out.reshape(R.shape[:-2] + (3,))


def left_jacobian(w) -> np.ndarray:
    """J_l(ω) (..., 3, 3): Exp(ω + δ) ≈ Exp(J_l δ)·Exp(ω)."""
    a, lead = _vec_input(w, "axis-angle w")
    out = np.empty((len(a), 3, 3))
    _map_vec_to_mat(a, out, 1)
    return out.reshape(lead + (3, 3))


def right_jacobian(w) -> np.ndarray:
    """J_r(ω) = J_l(−ω) (..., 3, 3): Exp(ω + δ) ≈ Exp(ω)·Exp(J_r δ) (gtsam's Rot3::ExpmapDerivative)."""
    return left_jacobian(-np.asarray(w, dtype=np.float64))


def left_jacobian_inv(w) -> np.ndarray:
    """J_l(ω)⁻¹ (..., 3, 3)."""
    a, lead = _vec_input(w, "axis-angle w")
    out = np.empty((len(a), 3, 3))
    _map_vec_to_mat(a, out, 2)
    return out.reshape(lead + (3, 3))


def right_jacobian_inv(w) -> np.ndarray:
    """J_r(ω)⁻¹ = J_l(−ω)⁻¹ (..., 3, 3) (gtsam's Rot3::LogmapDerivative at Exp(ω))."""
    return left_jacobian_inv(-np.asarray(w, dtype=np.float64))




# --------------------------------------------------------------------------- rigid-pose checks

ORTHO_TOL = 1e-5  # max |RᵀR − I| accepted for a rotation block (float32-sourced poses pass)


@njit(cache=True)
def pose_code_kernel(M, tol):
    """0 if the 4×4 ``M`` is a finite rigid transform, else 1 not finite, 2 last row not
    [0, 0, 0, 1] (to 1e-9), 3 rotation block not orthonormal within ``tol`` or det ≤ 0."""
    for i in range(4):
        for j in range(4):
            if not math.isfinite(M[i, j]):
                return 1
    if abs(M[3, 0]) > 1e-9 or abs(M[3, 1]) > 1e-9 or abs(M[3, 2]) > 1e-9 or abs(M[3, 3] - 1.0) > 1e-9:
        return 2
    for i in range(3):
        for j in range(3):
            s = M[0, i] * M[0, j] + M[1, i] * M[1, j] + M[2, i] * M[2, j]
            if abs(s - (1.0 if i == j else 0.0)) > tol:
                return 3
    det = (M[0, 0] * (M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1])
           - M[0, 1] * (M[1, 0] * M[2, 2] - M[1, 2] * M[2, 0])
           + M[0, 2] * (M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0]))
    if det <= 0.0:
        return 3
    return 0


@njit(cache=True)
def _first_bad_pose(a, tol):
    """(index, code) of the first bad 4×4 in a (N,4,4) (see :func:`pose_code_kernel`), or (−1, 0)."""
    for n in range(a.shape[0]):
        code = pose_code_kernel(a[n], tol)
        if code:
            return n, code
    return -1, 0


def as_pose_array(x):
    """``x`` with gtsam ``Pose3`` objects (anything with ``.matrix()``, or nested lists of them)
    replaced by their 4×4 matrices; arrays pass through unchanged."""
    if isinstance(x, np.ndarray):
        return x
    if hasattr(x, "matrix") and callable(x.matrix):
        return np.asarray(x.matrix(), dtype=np.float64)
    if isinstance(x, (list, tuple)) and len(x) and (
            hasattr(x[0], "matrix") or (isinstance(x[0], (list, tuple)) and len(x[0]) and hasattr(x[0][0], "matrix"))):
        return np.array([as_pose_array(e) for e in x], dtype=np.float64)
    return x


def check_poses(x, name: str, lead: tuple) -> np.ndarray:
    """Return ``x`` as C-contiguous float64 (*lead, 4, 4) rigid transforms, or raise InputError.

    ``lead`` lists the expected leading sizes (``None`` = any). Accepts 4×4 arrays and gtsam
    ``Pose3`` objects (or nested lists of them; anything with a ``.matrix()``). Rejects NaN/inf,
    a last row other than [0, 0, 0, 1], and rotation blocks that are not orthonormal with det +1
    (tolerance 1e-5 on RᵀR − I).
    """
    x = as_pose_array(x)
    a = check_array(x, name, (*lead, 4, 4), finite=False)
    n, code = _first_bad_pose(a.reshape(-1, 4, 4), ORTHO_TOL)
    if code:
        idx = tuple(int(i) for i in np.unravel_index(n, a.shape[:-2])) if a.ndim > 2 else ()
        where = f" (at index {idx})" if idx else ""
        what = {1: "contains NaN or inf",
                2: "last row is not [0, 0, 0, 1]",
                3: "rotation block is not a rotation (RᵀR ≠ I or det ≤ 0)"}[code]
        raise InputError(f"{name}: {what}{where}")
    return a


# --------------------------------------------------------------------------- rotations

def rotation_between(a, b) -> np.ndarray:
    """The smallest rotation R with R·a ∥ b (any non-zero 3-vectors; 180° about a perpendicular
    axis when they are opposite)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    v, c = np.cross(a, b), float(a @ b)
    if c < -1 + 1e-12:
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    V = hat(v)
    return np.eye(3) + V + V @ V / (1.0 + c)


def rotation_angle_deg(Ra, Rb=None) -> np.ndarray:
    """Geodesic angle (deg) between rotations (..., 3, 3) — of ``Ra`` itself when ``Rb`` is None —
    via the chordal distance ‖Ra − Rb‖_F = 2√2·sin(θ/2) (exact 0 for equal inputs)."""
    Ra = np.asarray(Ra, dtype=np.float64)
    Rb = np.eye(3) if Rb is None else np.asarray(Rb, dtype=np.float64)
    d = np.linalg.norm(Ra - Rb, axis=(-2, -1))
    return np.degrees(2.0 * np.arcsin(np.clip(d / (2.0 * np.sqrt(2.0)), 0.0, 1.0)))


def project_to_so3(M) -> np.ndarray:
    """The rotation nearest to a 3×3 matrix (Frobenius; SVD with the determinant fixed to +1)."""
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=np.float64))
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    return U @ S @ Vt


def look_at(centre, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """``w_T_c`` (4×4) of an OpenCV camera (x right, y down, z forward) at ``centre`` looking at
    ``target``, its x axis horizontal with respect to ``up`` (world z up by default)."""
    centre, target = np.asarray(centre, float), np.asarray(target, float)
    z = target - centre
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = centre
    return T


# --------------------------------------------------------------------------- similarities

_TINY_VAR = 1e-18  # m²: spread below which a point set counts as a single point


@dataclass(frozen=True)
class Similarity:
    """p ↦ s·R·p + t (``s = 1``: a rigid motion). Note the order: scale applied to the rotated
    point, unlike ``gtsam.Similarity3``'s s·(R·p + t') — :meth:`gtsam_parts` converts."""

    s: float
    R: np.ndarray
    t: np.ndarray

    @classmethod
    def identity(cls) -> "Similarity":
        return cls(1.0, np.eye(3), np.zeros(3))

    @property
    def matrix(self) -> np.ndarray:
        """4×4 homogeneous matrix [[s·R, t], [0, 1]]."""
        M = np.eye(4)
        M[:3, :3] = self.s * self.R
        M[:3, 3] = self.t
        return M

    def apply(self, points) -> np.ndarray:
        """Points (..., 3) → s·R·p + t."""
        p = np.asarray(points, dtype=np.float64)
        return self.s * p @ self.R.T + self.t

    def apply_poses(self, w_T_c) -> np.ndarray:
        """Poses (..., 4, 4): rotation R·R_c, centre s·R·c + t (camera axes are not scaled)."""
        P = np.array(w_T_c, dtype=np.float64)
        P[..., :3, :3] = self.R @ P[..., :3, :3]
        P[..., :3, 3] = self.apply(P[..., :3, 3])
        return P

    def apply_directions(self, v) -> np.ndarray:
        """Directions (..., 3) → R·v (unit length preserved; scale does not act on directions)."""
        return np.asarray(v, dtype=np.float64) @ self.R.T

    def apply_plane(self, plane) -> np.ndarray:
        """Plane (4,) [n, d] with n·x + d = 0 → the transformed plane [R·n, s·d − (R·n)·t]."""
        pl = check_array(plane, "plane", (4,))
        n = self.R @ pl[:3]
        return np.concatenate([n, [self.s * pl[3] - n @ self.t]])

    def compose(self, other: "Similarity") -> "Similarity":
        """self ∘ other: p ↦ self(other(p))."""
        return Similarity(self.s * other.s, self.R @ other.R, self.s * self.R @ other.t + self.t)

    def gtsam_parts(self) -> tuple[np.ndarray, np.ndarray, float]:
        """(R, t', s) of ``gtsam.Similarity3`` (which maps p → s·(R·p + t')): t' = t / s."""
        return self.R, self.t / self.s, self.s


def umeyama_batch(src: np.ndarray, dst: np.ndarray, w: np.ndarray, with_scale: bool):
    """Batched weighted Umeyama: src, dst (B, N, 3), w (B, N) ≥ 0 → s (B,), R (B,3,3), t (B,3).

    Minimises Σ_n w_n ‖dst_n − (s·R·src_n + t)‖². Batches with zero total weight give NaN.
    Coincident source points give s = 1.
    """
    w = np.where(np.isfinite(w), w, 0.0)
    use = w > 0
    src = np.where(use[..., None], src, 0.0)
    dst = np.where(use[..., None], dst, 0.0)
    wsum = w.sum(-1)
    ok = wsum > 0
    wn = w / np.where(ok, wsum, 1.0)[:, None]
    mu_s = np.einsum("bn,bnk->bk", wn, src)
    mu_d = np.einsum("bn,bnk->bk", wn, dst)
    xs = src - mu_s[:, None]
    xd = dst - mu_d[:, None]
    cov = np.einsum("bn,bni,bnj->bij", wn, xd, xs)
    U, D, Vt = np.linalg.svd(cov)
    sign = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    sign[sign == 0] = 1.0
    S = np.ones_like(D)
    S[:, 2] = sign
    R = U @ (S[:, :, None] * Vt)
    if with_scale:
        var = np.einsum("bn,bn->b", wn, (xs ** 2).sum(-1))
        big = var > _TINY_VAR
        s = np.where(big, (D * S).sum(-1) / np.where(big, var, 1.0), 1.0)
    else:
        s = np.ones(len(w))
    t = mu_d - s[:, None] * np.einsum("bij,bj->bi", R, mu_s)
    s = np.where(ok, s, np.nan)
    R = np.where(ok[:, None, None], R, np.nan)
    t = np.where(ok[:, None], t, np.nan)
    return s, R, t


def umeyama(src, dst, weights=None, with_scale: bool = True) -> Similarity:
    """Least-squares Sim(3) (``with_scale``) or SE(3) mapping ``src`` (N,3) onto ``dst`` (N,3).

    Umeyama (1991) with reflection correction; ``weights`` (N,) ≥ 0 (zero-weight points may be
    NaN). Minimises Σ w‖dst − (s·R·src + t)‖². One point gives R = I, s = 1; collinear points
    leave the rotation about their line arbitrary (residuals do not depend on it).
    """
    src = check_array(src, "umeyama src", (None, 3), finite=False)
    dst = check_array(dst, "umeyama dst", src.shape, finite=False)
    w = np.ones(len(src)) if weights is None else check_array(weights, "umeyama weights", (len(src),))
    if (w < 0).any():
        raise InputError("umeyama weights: must be non-negative")
    for a, name in ((src, "umeyama src"), (dst, "umeyama dst")):
        bad = (w > 0) & ~np.isfinite(a).all(-1)
        if bad.any():
            raise InputError(f"{name}: NaN or inf at index {(int(np.flatnonzero(bad)[0]),)}, which the mask marks valid")
    if not (w > 0).any():
        raise InputError("umeyama: no point with positive weight")
    s, R, t = umeyama_batch(src[None], dst[None], w[None], with_scale)
    return Similarity(float(s[0]), R[0], t[0])


__all__ = [
    "ORTHO_TOL", "Similarity", "as_pose_array", "check_poses", "coefficients_kernel", "exp_jl_kernel", "exp_kernel",
    "exp_so3", "hat", "jl_inv_kernel", "left_jacobian", "left_jacobian_inv", "log_kernel", "log_so3", "look_at",
    "pose_code_kernel", "project_to_so3", "right_jacobian", "right_jacobian_inv", "rotation_angle_deg",
    "rotation_between", "umeyama", "umeyama_batch",
]
