"""Pinhole cameras with OpenCV distortion: projection with Jacobians, undistortion, extrinsics.

Frames: a camera's pose is ``w_T_c = (R, t)`` (camera → world; OpenCV camera axes x right, y
down, z forward). Pixel (0, 0) is the centre of the top-left pixel, as in OpenCV. Units: metres,
pixels.

Model (OpenCV's 5-coefficient one, k1, k2, p1, p2, k3)::

    p_c = Rᵀ (p_w − t),   (x, y) = (X/Z, Y/Z),   r² = x² + y²
    c   = 1 + k1 r² + k2 r⁴ + k3 r⁶
    xd  = x c + 2 p1 x y + p2 (r² + 2x²),   yd = y c + p1 (r² + 2y²) + 2 p2 x y
    u   = fx xd + cx,   v = fy yd + cy

Jacobians: ``∂uv/∂p_c = diag(fx, fy) · ∂(xd, yd)/∂(x, y) · [[1, 0, −x], [0, 1, −y]] / Z``;
``∂uv/∂p_w = ∂uv/∂p_c · Rᵀ``; for the right perturbation ``w_T_c · Exp([ω, v])`` (gtsam's Pose3
retract) ``∂p_c/∂ω = [p_c]×`` and ``∂p_c/∂v = −I``.

Points with Z ≤ ``MIN_DEPTH`` are reported invalid (uv and Jacobians 0, never NaN). The
distortion polynomial is only invertible inside some radius; far outside the field of view a
point can still project (validly, by this definition) to a misleading pixel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numba import njit

from trophies_graph.errors import InputError, check_array
from trophies_graph.geometry import check_poses, exp_so3, log_so3


@dataclass(frozen=True)
class Intrinsics:
    """Focal lengths and principal point (px), image size (px), OpenCV distortion (k1,k2,p1,p2,k3)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    dist: tuple[float, float, float, float, float] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))

    def __post_init__(self):
        vals = np.array([self.fx, self.fy, self.cx, self.cy], dtype=float)
        if not np.isfinite(vals).all() or self.fx <= 0 or self.fy <= 0:
            raise InputError(f"intrinsics: focal lengths must be positive and finite, got fx={self.fx}, fy={self.fy}")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise InputError(f"intrinsics: image size must be positive, got {self.width}×{self.height}")
        d = check_array(self.dist, "intrinsics dist (k1, k2, p1, p2, k3)", (None,))
        if len(d) > 5:
            raise InputError(f"intrinsics dist: at most 5 coefficients (k1,k2,p1,p2,k3), got {len(d)}")
        object.__setattr__(self, "dist", tuple(float(v) for v in np.pad(d, (0, 5 - len(d)))))
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_K(cls, K, width: int, height: int, dist=(0.0,) * 5) -> "Intrinsics":
        K = check_array(K, "camera matrix K", (3, 3))
        return cls(K[0, 0], K[1, 1], K[0, 2], K[1, 2], width, height, tuple(np.ravel(dist)))

    def as_array(self) -> np.ndarray:
        """(9,) [fx, fy, cx, cy, k1, k2, p1, p2, k3], the layout numba kernels take."""
        return np.array([self.fx, self.fy, self.cx, self.cy, *self.dist])


# ============================================================================ projection

#: Points with camera-frame depth z ≤ MIN_DEPTH (m) are invalid (behind or on the camera plane).
MIN_DEPTH = 1e-6


def intrinsics_array(intrinsics) -> np.ndarray:
    """(C, 9) float64 [fx, fy, cx, cy, k1, k2, p1, p2, k3] of a list of :class:`Intrinsics`.

    An (C, 9) array is checked and passed through, so prepared callers pay nothing twice.
    """
    if isinstance(intrinsics, Intrinsics):
        intrinsics = [intrinsics]
    if isinstance(intrinsics, np.ndarray):
        a = check_array(intrinsics, "intrinsics array [fx, fy, cx, cy, k1, k2, p1, p2, k3]", (None, 9))
        if (a[:, :2] <= 0).any():
            raise InputError("intrinsics array: focal lengths fx, fy must be positive")
        return a
    try:
        items = list(intrinsics)
    except TypeError:
        raise InputError(f"intrinsics: expected a list of Intrinsics, got {type(intrinsics).__name__}") from None
    for i, k in enumerate(items):
        if not isinstance(k, Intrinsics):
            raise InputError(f"intrinsics[{i}]: expected an Intrinsics, got {type(k).__name__}")
    if not items:
        raise InputError("intrinsics: the list of cameras is empty")
    return np.ascontiguousarray([k.as_array() for k in items])


@njit(cache=True, error_model="numpy")
def distort_kernel(intr, x, y):
    """OpenCV distortion of normalised coordinates (x, y) = (X/Z, Y/Z).

    ``intr`` is the (9,) array of :meth:`Intrinsics.as_array`. With r² = x² + y²,
    ``c = 1 + k1 r² + k2 r⁴ + k3 r⁶``:
    ``xd = x c + 2 p1 x y + p2 (r² + 2x²)``, ``yd = y c + p1 (r² + 2y²) + 2 p2 x y``.
    Returns (xd, yd, ∂xd/∂x, ∂xd/∂y, ∂yd/∂x, ∂yd/∂y).
    """
    k1, k2, p1, p2, k3 = intr[4], intr[5], intr[6], intr[7], intr[8]
    r2 = x * x + y * y
    r4 = r2 * r2
    r6 = r4 * r2
    a1 = 2.0 * x * y
    a2 = r2 + 2.0 * x * x
    a3 = r2 + 2.0 * y * y
    cdist = 1.0 + k1 * r2 + k2 * r4 + k3 * r6
    xd = x * cdist + p1 * a1 + p2 * a2
    yd = y * cdist + p1 * a3 + p2 * a1
    dc = 2.0 * (k1 + 2.0 * k2 * r2 + 3.0 * k3 * r4)  # ∂c/∂r² · 2
    jxx = cdist + x * x * dc + 2.0 * p1 * y + 6.0 * p2 * x
    jxy = x * y * dc + 2.0 * p1 * x + 2.0 * p2 * y
    jyx = jxy
    jyy = cdist + y * y * dc + 6.0 * p1 * y + 2.0 * p2 * x
    return xd, yd, jxx, jxy, jyx, jyy


@njit(cache=True, error_model="numpy")
def project_point_scalar(fx, fy, cx, cy, k1, k2, p1, p2, k3, X, Y, Z):
    """Project one camera-frame point (X, Y, Z) (m) to pixels with OpenCV distortion.

    Scalars only (no arrays, so it inlines into loops without overhead). Returns
    (u, v, valid, J00, J01, J02, J10, J11, J12) with J = ∂(u, v)/∂(X, Y, Z) (2×3):
    u = fx·xd + cx, v = fy·yd + cy (see :func:`distort_kernel`), and with (x, y) = (X, Y)/Z,
    ``J = diag(fx, fy) · ∂(xd, yd)/∂(x, y) · [[1, 0, −x], [0, 1, −y]] / Z``.
    For Z ≤ MIN_DEPTH returns (0, 0, False, 0, …, 0).
    """
    if not Z > MIN_DEPTH:
        return 0.0, 0.0, False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    iz = 1.0 / Z
    x = X * iz
    y = Y * iz
    r2 = x * x + y * y
    r4 = r2 * r2
    r6 = r4 * r2
    a1 = 2.0 * x * y
    a2 = r2 + 2.0 * x * x
    a3 = r2 + 2.0 * y * y
    cdist = 1.0 + k1 * r2 + k2 * r4 + k3 * r6
    xd = x * cdist + p1 * a1 + p2 * a2
    yd = y * cdist + p1 * a3 + p2 * a1
    dc = 2.0 * (k1 + 2.0 * k2 * r2 + 3.0 * k3 * r4)
    jxy = x * y * dc + 2.0 * p1 * x + 2.0 * p2 * y
    a = fx * (cdist + x * x * dc + 2.0 * p1 * y + 6.0 * p2 * x) * iz
    b = fx * jxy * iz
    c = fy * jxy * iz
    d = fy * (cdist + y * y * dc + 6.0 * p1 * y + 2.0 * p2 * x) * iz
    return (xd * fx + cx, yd * fy + cy, True,
            a, b, -(a * x + b * y), c, d, -(c * x + d * y))


@njit(cache=True, error_model="numpy")
def project_point_kernel(intr, X, Y, Z, J):
    """Array form of :func:`project_point_scalar`: ``intr`` (9,) from :meth:`Intrinsics.as_array`.

    Returns (u, v, valid) and writes J (2×3) = ∂(u, v)/∂(X, Y, Z) (0 when not valid).
    """
    u, v, ok, J[0, 0], J[0, 1], J[0, 2], J[1, 0], J[1, 1], J[1, 2] = project_point_scalar(
        intr[0], intr[1], intr[2], intr[3], intr[4], intr[5], intr[6], intr[7], intr[8], X, Y, Z)
    return u, v, ok


@njit(cache=True, error_model="numpy")
def _project_many(intr, w_T_c, P, uv, valid, d_point, d_pose, jac):
    R = w_T_c[:3, :3]
    J = np.empty((2, 3))
    for n in range(P.shape[0]):
        dx = P[n, 0] - w_T_c[0, 3]
        dy = P[n, 1] - w_T_c[1, 3]
        dz = P[n, 2] - w_T_c[2, 3]
        X = R[0, 0] * dx + R[1, 0] * dy + R[2, 0] * dz  # p_c = Rᵀ (p_w − t)
        Y = R[0, 1] * dx + R[1, 1] * dy + R[2, 1] * dz
        Z = R[0, 2] * dx + R[1, 2] * dy + R[2, 2] * dz
        u, v, ok = project_point_kernel(intr, X, Y, Z, J)
        uv[n, 0] = u
        uv[n, 1] = v
        valid[n] = ok
        if jac:
            for i in range(2):
                # ∂uv/∂p_w = J Rᵀ
                for k in range(3):
                    d_point[n, i, k] = J[i, 0] * R[k, 0] + J[i, 1] * R[k, 1] + J[i, 2] * R[k, 2]
                # ∂uv/∂ω = J [p_c]×, ∂uv/∂v = −J
                d_pose[n, i, 0] = J[i, 1] * Z - J[i, 2] * Y
                d_pose[n, i, 1] = J[i, 2] * X - J[i, 0] * Z
                d_pose[n, i, 2] = J[i, 0] * Y - J[i, 1] * X
                d_pose[n, i, 3] = -J[i, 0]
                d_pose[n, i, 4] = -J[i, 1]
                d_pose[n, i, 5] = -J[i, 2]


class Projection(NamedTuple):
    """Result of :func:`project` for N points.

    ``uv`` (N,2) px; ``valid`` (N,) bool, False where the point is not in front of the camera
    (z ≤ MIN_DEPTH; there uv and the Jacobians are 0, never NaN); ``d_point`` (N,2,3) and
    ``d_pose`` (N,2,6) when Jacobians were requested, else None.
    """

    uv: np.ndarray
    valid: np.ndarray
    d_point: np.ndarray | None = None
    d_pose: np.ndarray | None = None


def project(intrinsics: Intrinsics, w_T_c, points_w, jacobians: bool = False) -> Projection:
    """Project world points (N,3) m into one camera with pose ``w_T_c`` (4×4, camera → world).

    ``p_c = Rᵀ (p_w − t)`` with (R, t) = w_T_c, then OpenCV distortion and pinhole (px).
    With ``jacobians=True`` also returns ``d_point = ∂uv/∂p_w = J_π Rᵀ`` (N,2,3) and
    ``d_pose`` (N,2,6) w.r.t. the right perturbation ξ = [ω, v] of w_T_c (``w_T_c·Exp(ξ)``,
    gtsam's Pose3 retract): ``∂p_c/∂ω = [p_c]×``, ``∂p_c/∂v = −I``.
    """
    if not isinstance(intrinsics, Intrinsics):
        raise InputError(f"intrinsics: expected an Intrinsics, got {type(intrinsics).__name__}")
    intr = intrinsics.as_array()
    pose = check_poses(w_T_c, "camera pose w_T_c", ())
    P = check_array(points_w, "points_w", (None, 3))
    N = len(P)
    uv = np.empty((N, 2))
    valid = np.empty(N, dtype=np.bool_)
    if jacobians:
        d_point, d_pose = np.empty((N, 2, 3)), np.empty((N, 2, 6))
    else:
        d_point = d_pose = np.empty((0, 2, 3))
    _project_many(intr, pose, P, uv, valid, d_point, d_pose, bool(jacobians))
    if not jacobians:
        return Projection(uv, valid)
    return Projection(uv, valid, d_point, d_pose)


# ============================================================================ undistortion


@njit(cache=True, error_model="numpy")
def _undistort_many(intr, uv, xy, ok, tol, max_iter):
    fx, fy, cx, cy = intr[0], intr[1], intr[2], intr[3]
    for n in range(uv.shape[0]):
        xd = (uv[n, 0] - cx) / fx
        yd = (uv[n, 1] - cy) / fy
        x, y = xd, yd
        ex, ey, a, b, c, d = distort_kernel(intr, x, y)
        rx, ry = ex - xd, ey - yd
        err = math.hypot(fx * rx, fy * ry)
        it = 0
        while err > tol and it < max_iter:
            it += 1
            det = a * d - b * c
            if det == 0.0 or not math.isfinite(det):
                break
            sx = (d * rx - b * ry) / det
            sy = (a * ry - c * rx) / det
            step = 1.0
            improved = False
            for _ in range(30):  # backtracking: accept the first step that lowers the residual
                nx, ny = x - step * sx, y - step * sy
                ex2, ey2, a2, b2, c2, d2 = distort_kernel(intr, nx, ny)
                rx2, ry2 = ex2 - xd, ey2 - yd
                err2 = math.hypot(fx * rx2, fy * ry2)
                if err2 < err:
                    x, y, a, b, c, d, rx, ry, err = nx, ny, a2, b2, c2, d2, rx2, ry2, err2
                    improved = True
                    break
                step *= 0.5
            if not improved:
                break
        xy[n, 0] = x
        xy[n, 1] = y
        ok[n] = err <= tol * 1e3 and math.isfinite(err)


class Undistorted(NamedTuple):
    """Result of :func:`undistort_pixels` for N pixels.

    ``uv`` (N,2) undistorted pixels (same K, no distortion); ``rays`` (N,3) unit bearing vectors
    in the camera frame (z > 0); ``converged`` (N,) bool: re-distorting reproduces the input to
    1e-9 px (False outside the region where the distortion polynomial is invertible; the entry is
    then the best iterate, still finite).
    """

    uv: np.ndarray
    rays: np.ndarray
    converged: np.ndarray


def undistort_pixels(intrinsics: Intrinsics, uv) -> Undistorted:
    """Invert OpenCV distortion for pixels ``uv`` (N,2) by damped Newton iterations.

    Solves ``distort(x, y) = ((u − cx)/fx, (v − cy)/fy)`` for normalised coordinates (x, y)
    starting at the distorted point; returns undistorted pixels ``(fx x + cx, fy y + cy)`` and
    unit rays ``(x, y, 1)/‖(x, y, 1)‖``.
    """
    if not isinstance(intrinsics, Intrinsics):
        raise InputError(f"intrinsics: expected an Intrinsics, got {type(intrinsics).__name__}")
    intr = intrinsics.as_array()
    px = check_array(uv, "pixels uv", (None, 2))
    xy = np.empty_like(px)
    ok = np.empty(len(px), dtype=np.bool_)
    _undistort_many(intr, px, xy, ok, 1e-12, 100)
    out = np.empty_like(px)
    out[:, 0] = intr[0] * xy[:, 0] + intr[2]
    out[:, 1] = intr[1] * xy[:, 1] + intr[3]
    rays = np.concatenate([xy, np.ones((len(px), 1))], axis=1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    return Undistorted(out, rays, ok)


# ============================================================================ extrinsics


def opencv_to_w_T_c(rvec, tvec) -> np.ndarray:
    """OpenCV / Pose2Sim extrinsics (``x_c = R·X + t``, R = Rodrigues(rvec)) → ``w_T_c``.

    ``w_T_c = [Rᵀ | −Rᵀ t]``. rvec, tvec of shape (3,) or (3,1) give one 4×4; (N,3) give (N,4,4).
    """
    r = np.asarray(rvec, dtype=np.float64)
    t = np.asarray(tvec, dtype=np.float64)
    single = r.shape in ((3,), (3, 1))
    r = check_array(r.reshape(1, 3) if single else r, "rvec (Rodrigues vector, rad)", (None, 3))
    N = len(r)
    if single and t.shape in ((3,), (3, 1)):
        t = t.reshape(1, 3)
    t = check_array(t, "tvec (m)", (N, 3))
    R = exp_so3(r)  # c_R_w
    out = np.zeros((N, 4, 4))
    out[:, :3, :3] = R.transpose(0, 2, 1)
    out[:, :3, 3] = -np.einsum("nji,nj->ni", R, t)
    out[:, 3, 3] = 1.0
    return out[0] if single else out


def w_T_c_to_opencv(w_T_c) -> tuple[np.ndarray, np.ndarray]:
    """``w_T_c`` (4,4) or (N,4,4) → OpenCV (rvec, tvec) of shape (3,) or (N,3): ``x_c = R·X + t``."""
    a = np.asarray(w_T_c.matrix() if hasattr(w_T_c, "matrix") else w_T_c, dtype=np.float64)
    single = a.ndim == 2
    T = check_poses(a[None] if single else a, "camera pose w_T_c", (None,))
    R = T[:, :3, :3].transpose(0, 2, 1)  # c_R_w
    rvec = log_so3(R)
    tvec = -np.einsum("nij,nj->ni", R, T[:, :3, 3])
    return (rvec[0], tvec[0]) if single else (rvec, tvec)
